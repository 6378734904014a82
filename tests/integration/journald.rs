//! Native journald logging and audit events (docs/operations.md "Logs").
//!
//! `cellguard run` is started the way systemd starts it, with `$JOURNAL_STREAM` naming its
//! stderr, inside a private mount namespace where `/run/systemd/journal/socket` is a socket this
//! test binds. The daemon cannot tell it from journald (the protocol is one datagram per event,
//! `KEY=value` lines), so the test reads exactly what journald would store: the fields of
//! state changes, resets, reloads and the shutdown stop, each with its `AUDIT=` kind. A real
//! journald on the machine is not touched (the namespace hides it), so the test runs the same
//! with or without one. Needs root and `unshare` (util-linux); it fails loudly without them.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::fs::MetadataExt;
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cellguard::demo::{DEMO_CONFIG, sim_config_text};
use cellguard::sim::camera::Scenario;
use cellguard::sim::robot::{SimRobot, SimRobotOptions};

use crate::util::temp_dir;

type Entry = BTreeMap<String, String>;

/// Parses one native-protocol datagram (systemd's `journal-native-protocol`): `KEY=value\n`, or
/// `KEY\n` + little-endian u64 length + value + `\n` for values with newlines.
fn parse_datagram(mut data: &[u8]) -> Result<Entry, String> {
    let mut entry = Entry::new();
    while !data.is_empty() {
        let line_end = data
            .iter()
            .position(|b| *b == b'\n')
            .ok_or("field without a newline")?;
        let line = &data[..line_end];
        if let Some(eq) = line.iter().position(|b| *b == b'=') {
            let key = String::from_utf8_lossy(&line[..eq]).into_owned();
            entry.insert(key, String::from_utf8_lossy(&line[eq + 1..]).into_owned());
            data = &data[line_end + 1..];
        } else {
            let key = String::from_utf8_lossy(line).into_owned();
            let rest = &data[line_end + 1..];
            let len_bytes: [u8; 8] = rest
                .get(..8)
                .and_then(|b| b.try_into().ok())
                .ok_or("binary field without a length")?;
            let len = usize::try_from(u64::from_le_bytes(len_bytes)).map_err(|e| e.to_string())?;
            let value = rest.get(8..8 + len).ok_or("binary field cut short")?;
            if rest.get(8 + len) != Some(&b'\n') {
                return Err("binary field not newline-terminated".into());
            }
            entry.insert(key, String::from_utf8_lossy(value).into_owned());
            data = &rest[9 + len..];
        }
    }
    Ok(entry)
}

#[test]
fn the_native_protocol_parser_reads_both_field_forms() {
    let mut datagram = b"MESSAGE=hi\nCAUSE=x\n".to_vec();
    datagram.extend_from_slice(b"DETAIL\n");
    datagram.extend_from_slice(&5u64.to_le_bytes());
    datagram.extend_from_slice(b"a\nb c\n");
    let entry = parse_datagram(&datagram).expect("parses");
    assert_eq!(entry["MESSAGE"], "hi");
    assert_eq!(entry["CAUSE"], "x");
    assert_eq!(entry["DETAIL"], "a\nb c");
    assert!(parse_datagram(b"DETAIL\n\x09\0\0\0\0\0\0\0ab\n").is_err());
}

fn free_addr() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    listener.local_addr().expect("addr")
}

fn post_reset(addr: SocketAddr) -> String {
    let mut stream = TcpStream::connect(addr).expect("connect http");
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    write!(
        stream,
        "POST /api/reset HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}"
    )
    .expect("write");
    let mut response = String::new();
    let _ = stream.read_to_string(&mut response);
    response
}

#[test]
fn under_systemd_events_go_to_journald_as_native_fields_with_audit_kinds() {
    let is_root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    assert!(
        is_root,
        "this test needs root (a private mount namespace for the journal socket); CI runs as root"
    );
    let dir = temp_dir("journald");
    let socket_path = dir.join("journal.socket");
    let _ = std::fs::remove_file(&socket_path);
    let journal = UnixDatagram::bind(&socket_path).expect("bind the journal socket");
    journal
        .set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");

    let sim = SimRobot::start(SimRobotOptions::default()).expect("sim-robot starts");
    let scenario = Scenario::by_name_or_path("demo").expect("demo scenario");
    let http = free_addr();
    let skeleton = free_addr();
    let mut table: toml::Table =
        toml::from_str(&sim_config_text(DEMO_CONFIG, &scenario, Some(&sim.ports())).expect("cfg"))
            .expect("toml");
    let set = |table: &mut toml::Table, section: &str, key: &str, value: toml::Value| {
        table
            .get_mut(section)
            .and_then(|s| s.as_table_mut())
            .expect("section")
            .insert(key.into(), value);
    };
    set(&mut table, "http", "listen", http.to_string().into());
    set(
        &mut table,
        "sensors",
        "skeleton_listen",
        skeleton.to_string().into(),
    );
    let config_path = dir.join("cellguard.toml");
    let config_text = toml::to_string(&table).expect("encode");
    std::fs::write(&config_path, &config_text).expect("write config");

    // systemd's check (systemd.exec(5)): JOURNAL_STREAM is the device:inode of stderr.
    let stderr_path = dir.join("stderr.log");
    let stderr = std::fs::File::create(&stderr_path).expect("stderr file");
    let meta = stderr.metadata().expect("stat");
    let mut child = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "--", "sh", "-c"])
        .arg(
            "mount -t tmpfs tmpfs /run && mkdir -p /run/systemd/journal \
             && ln -s \"$0\" /run/systemd/journal/socket && exec \"$@\"",
        )
        .arg(&socket_path)
        .arg(env!("CARGO_BIN_EXE_cellguard"))
        .arg("run")
        .arg("--config")
        .arg(&config_path)
        .env("JOURNAL_STREAM", format!("{}:{}", meta.dev(), meta.ino()))
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("unshare runs (util-linux)");

    let mut camera = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .args(["sim-camera", "--scenario", "demo", "--connect"])
        .arg(skeleton.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("sim-camera");

    let mut entries: Vec<Entry> = Vec::new();
    let mut buf = vec![0u8; 256 * 1024];
    let mut reset_sent = false;
    let mut reloads_written = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    let has = |entries: &[Entry], audit: &str, extra: &dyn Fn(&Entry) -> bool| {
        entries
            .iter()
            .any(|e| e.get("AUDIT").map(String::as_str) == Some(audit) && extra(e))
    };
    let wanted = |entries: &[Entry]| {
        has(entries, "state_change", &|e| {
            e.contains_key("STATE") && e.contains_key("CAUSE") && e.contains_key("SEPARATION_M")
        }) && has(entries, "reset", &|e| e.contains_key("PEER"))
            && has(entries, "reload", &|e| {
                e.get("RESULT").map(String::as_str) == Some("applied")
            })
            && has(entries, "reload", &|e| {
                e.get("RESULT").map(String::as_str) == Some("rejected")
            })
            && entries
                .iter()
                .any(|e| e.contains_key("CAMERA") && e.contains_key("PEER"))
    };
    while Instant::now() < deadline && !wanted(&entries) {
        if let Ok(n) = journal.recv(&mut buf) {
            let entry = parse_datagram(&buf[..n])
                .unwrap_or_else(|e| panic!("bad datagram ({e}): {:?}", &buf[..n]));
            entries.push(entry);
        }
        let started = entries
            .iter()
            .any(|e| e.get("AUDIT").map(String::as_str) == Some("state_change"));
        if started && !reset_sent {
            let _ = post_reset(http);
            reset_sent = true;
        }
        // A valid edit (level) then an invalid one (unknown key), each seen by the file watch.
        let reloads = entries
            .iter()
            .filter(|e| e.get("AUDIT").map(String::as_str) == Some("reload"))
            .count();
        if started && reloads == reloads_written && reloads_written < 2 {
            let text = if reloads_written == 0 {
                config_text.replace("level = \"info\"", "level = \"info,cellguard=info\"")
            } else {
                format!("{config_text}\n[bogus]\n")
            };
            std::fs::write(&config_path, text).expect("edit config");
            reloads_written += 1;
        }
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
    }
    // SIGTERM: the daemon's own shutdown stop is an audit event too.
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let stop_deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < stop_deadline
        && !has(&entries, "stop", &|e| {
            e.get("CAUSE").map(String::as_str) == Some("shutdown")
        })
    {
        if let Ok(n) = journal.recv(&mut buf) {
            entries.push(parse_datagram(&buf[..n]).expect("datagram"));
        }
    }
    let _ = camera.kill();
    let _ = camera.wait();
    let status = child.wait().expect("daemon exits");
    sim.shutdown();
    let stderr_text = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    let summary: Vec<String> = entries
        .iter()
        .map(|e| format!("{:?}", e))
        .take(40)
        .collect();
    assert!(
        wanted(&entries),
        "missing journal fields; daemon {status:?}, stderr:\n{stderr_text}\nentries:\n{}",
        summary.join("\n")
    );
    assert!(
        has(&entries, "stop", &|e| e.get("CAUSE").map(String::as_str)
            == Some("shutdown")),
        "no AUDIT=stop CAUSE=shutdown: {}",
        summary.join("\n")
    );
    // tracing-journald probes the socket with one empty datagram when it starts.
    assert!(entries.first().is_some_and(Entry::is_empty), "{summary:?}");
    for e in entries.iter().skip(1) {
        assert_eq!(
            e.get("SYSLOG_IDENTIFIER").map(String::as_str),
            Some("cellguard"),
            "{e:?}"
        );
        assert!(
            e.contains_key("MESSAGE") && e.contains_key("PRIORITY"),
            "{e:?}"
        );
    }
    let change = entries
        .iter()
        .find(|e| e.get("AUDIT").map(String::as_str) == Some("state_change"))
        .expect("state change");
    assert_eq!(change.get("STATE"), change.get("TO"), "{change:?}");
    assert_eq!(change["MESSAGE"], "safety state changed", "{change:?}");
    // Native logging replaces stderr output: the journal must not get every line twice.
    assert!(
        !stderr_text.contains("safety state changed"),
        "events also went to stderr:\n{stderr_text}"
    );
    let _ = std::fs::remove_dir_all(dir);
}
