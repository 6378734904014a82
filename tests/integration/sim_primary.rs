//! The simulator's secondary port (30002) read with the daemon-side decoder
//! (`protocol::primary`): the version message picks the robot-state layout, the sub-packages
//! have that layout's lengths on the wire (`RobotModeData`/`MasterBoardData`/`CartesianInfo`
//! 38/72/53 bytes on 3.1, 46/74/101 on 3.4, 47/75/101 on 5.11), the digital inputs show in
//! `MasterBoardData`, and a `movej` sent to the same port is seen running and then stopped in
//! `RobotModeData`, with the joints and the cartesian info at the target. The realtime port
//! (30003) follows the version too (1044/1060/1220 bytes). python-urx's view of the same
//! streams is `tests/interop/test_urx.py`.

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use cellguard::kinematics::{RobotModel, pose_to_ur};
use cellguard::protocol::primary::{
    CartesianInfo, Layout, MasterBoardData, Package, RobotMessage, RobotModeData, SubPackage,
};
use cellguard::protocol::realtime::{self, RealtimeState};
use cellguard::protocol::rtde::ControllerVersion;
use cellguard::sim::robot::{SimRobot, SimRobotOptions};

const WAIT: Duration = Duration::from_secs(20);
const Q0: [f64; 6] = [0.1, -1.2, 1.1, -1.4, -1.5, 0.2];
const TARGET: [f64; 6] = [0.4, -1.1, 1.0, -1.4, -1.5, 0.3];

/// One package off the stream: its raw bytes and what `decode` made of them.
async fn next_package<T>(
    stream: &mut TcpStream,
    buf: &mut Vec<u8>,
    decode: impl Fn(&[u8]) -> Result<Option<(T, usize)>, cellguard::protocol::primary::DecodeError>,
) -> (Vec<u8>, T) {
    loop {
        if let Some((p, used)) = decode(buf).expect("the simulator's package decodes") {
            return (buf.drain(..used).collect(), p);
        }
        let mut chunk = [0u8; 4096];
        let n = tokio::time::timeout(WAIT, stream.read(&mut chunk))
            .await
            .expect("a package within the deadline")
            .unwrap();
        assert!(n > 0, "the simulator closed the secondary port");
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// (subtype, length) of each robot-state sub-package, read from the raw bytes.
fn sub_lengths(raw: &[u8]) -> Vec<(u8, usize)> {
    let mut out = Vec::new();
    let mut rest = &raw[5..];
    while rest.len() >= 5 {
        let len = u32::from_be_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        out.push((rest[4], len));
        rest = &rest[len..];
    }
    out
}

fn master_board(p: &Package, layout: Layout) -> MasterBoardData {
    let Package::RobotState(subs) = p else {
        panic!("not a robot state: {p:?}");
    };
    let data = subs.iter().find_map(|s| match s {
        SubPackage::Unknown { subtype: 3, data } => Some(data),
        _ => None,
    });
    MasterBoardData::decode(data.expect("a master board sub-package"), layout).unwrap()
}

fn parts(p: &Package) -> (RobotModeData, [f64; 6], CartesianInfo) {
    let Package::RobotState(subs) = p else {
        panic!("not a robot state: {p:?}");
    };
    let mode = subs.iter().find_map(|s| match s {
        SubPackage::RobotMode(m) => Some(m.clone()),
        _ => None,
    });
    let q = subs.iter().find_map(|s| match s {
        SubPackage::Joint(j) => Some(j.map(|j| j.q_actual)),
        _ => None,
    });
    let cart = subs.iter().find_map(|s| match s {
        SubPackage::Cartesian(c) => Some(*c),
        _ => None,
    });
    (mode.unwrap(), q.unwrap(), cart.unwrap())
}

fn near(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[tokio::test]
async fn secondary_stream_layout_follows_the_controller_version_and_shows_a_movej_running() {
    let fk = RobotModel::by_name("ur10").unwrap();
    for (version, layout, mode_len, cart_len, rt_layout) in [
        ("3.1.18024.0", Layout::V3_0, 38, 53, realtime::Layout::V1044),
        ("3.4.5.100", Layout::V3_2, 46, 101, realtime::Layout::V1060),
        (
            "5.11.0.108249",
            Layout::V3_5,
            47,
            101,
            realtime::Layout::V1220,
        ),
    ] {
        let sim = SimRobot::start(SimRobotOptions {
            controller_version: ControllerVersion::parse(version).unwrap(),
            q0: Q0,
            ..SimRobotOptions::default()
        })
        .unwrap();
        let mut rt = TcpStream::connect(sim.ports().realtime).await.unwrap();
        let mut rt_buf = Vec::new();
        let (raw, (state, found)) = next_package(&mut rt, &mut rt_buf, |b: &[u8]| {
            Ok(RealtimeState::decode(b)
                .expect("the simulator's realtime packet decodes")
                .map(|(s, l, used)| ((s, l), used)))
        })
        .await;
        assert_eq!(
            (found, raw.len()),
            (rt_layout, rt_layout.len()),
            "{version}"
        );
        assert_eq!(state.q_actual, Q0, "{version}");
        drop(rt);

        let mut stream = TcpStream::connect(sim.ports().secondary).await.unwrap();
        let mut buf = Vec::new();

        // The version message comes first and names the layout of what follows.
        let (_, first) = next_package(&mut stream, &mut buf, Package::decode).await;
        let Package::RobotMessage(RobotMessage::Version { major, minor, .. }) = first else {
            panic!("{version}: the first package is not the version message: {first:?}");
        };
        let found = Layout::for_version(major.into(), minor.into());
        assert_eq!(found, Some(layout), "{version}");

        let decode = |b: &[u8]| Package::decode_with(b, layout);
        let (raw, state) = next_package(&mut stream, &mut buf, decode).await;
        assert_eq!(
            sub_lengths(&raw),
            [
                (0, mode_len),
                (1, 251),
                (3, layout.master_board_len()),
                (4, cart_len)
            ],
            "{version}"
        );
        if layout != Layout::V3_5 {
            // The newest layout cannot read an older controller: the layout matters.
            assert!(
                Package::decode_with(&raw, Layout::V3_5).is_err(),
                "{version}"
            );
        }
        let (mode, q, cart) = parts(&state);
        assert_eq!((mode.robot_mode, mode.program_running), (7, false));
        assert_eq!(q, Q0, "{version}");
        assert_eq!(cart.tcp, pose_to_ur(&fk.fk(&Q0).tcp), "{version}");
        assert_eq!(master_board(&state, layout).digital_input_bits, 0);

        // The digital input bank shows in the master board data (standard 3, tool 1).
        sim.set_digital_inputs(1 << 3 | 1 << 17);
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            let (_, p) = next_package(&mut stream, &mut buf, decode).await;
            if master_board(&p, layout).digital_input_bits == 1 << 3 | 1 << 17 {
                break;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "{version}: the inputs never showed"
            );
        }

        // A one-line program on the same port, as python-urx sends it: the stream shows it
        // running, then stopped with the arm at the target. The flag is recorded as a
        // sequence (10 Hz packages), not raced for. At 0.2 rad/s the move lasts about 1.5 s,
        // longer than the simulator's catch-up after a stall (1 s), so a loaded host cannot
        // step over the whole program between two packages.
        stream
            .write_all(b"movej([0.4,-1.1,1.0,-1.4,-1.5,0.3], a=1.0, v=0.2, r=0)\n")
            .await
            .unwrap();
        let mut running = vec![false];
        let deadline = tokio::time::Instant::now() + WAIT;
        let (q, cart) = loop {
            let (_, p) = next_package(&mut stream, &mut buf, decode).await;
            let (mode, q, cart) = parts(&p);
            if running.last() != Some(&mode.program_running) {
                running.push(mode.program_running);
            }
            if running.len() >= 3 && !mode.program_running {
                break (q, cart);
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "{version}: the program never ran and ended: {running:?}"
            );
        };
        assert_eq!(running, [false, true, false], "{version}");
        assert!(near(&q, &TARGET, 1e-9), "{version}: {q:?}");
        assert!(
            near(&cart.tcp, &pose_to_ur(&fk.fk(&TARGET).tcp), 1e-9),
            "{version}"
        );
        sim.shutdown();
    }
}
