//! Criterion benchmark of the depth path (issue 5 target: a 512x424 frame from depth bytes to
//! separation in <= 5 ms median on one core): frame decode, deprojection through the ray
//! table, world transform, crop, background removal, voxel outlier guard, robot self-filter
//! and separation; and the free-space range image of the same frame (`clears_ghosts`). The
//! frame is the simulated camera's render of `reach_over_table` (floor, table, a person
//! reaching over it). After criterion, a 1000-run loop prints median and p99.
//! Figures go to `docs/benchmarks.md`.

use std::hint::black_box;
use std::io::Write;
use std::time::Instant;

use cellguard::geometry::{RobotGeometry, robot_capsules};
use cellguard::kinematics::RobotModel;
use cellguard::perception::depth::PixelCentre;
use cellguard::perception::pointcloud::{
    Aabb, Background, CameraCloud, CloudSettings, self_filter_and_separation,
};
use cellguard::protocol::sensor::{
    DepthEncoding, DepthHeader, decode_depth_frame, encode_depth_frame,
};
use cellguard::sim::camera::Scenario;
use cellguard::sim::camera::render::DepthRenderer;
use criterion::{Criterion, criterion_group, criterion_main};

fn frame_bytes(depth: &[u16], camera: &cellguard::sim::camera::scenario::SimCameraSpec) -> Vec<u8> {
    let header = DepthHeader {
        v: 1,
        kind: "depth".into(),
        camera_id: camera.id.clone(),
        seq: 1,
        t_capture_ns: 0,
        width: camera.depth_size.0,
        height: camera.depth_size.1,
        encoding: Some(DepthEncoding::U16leMm),
        intrinsics: Some(camera.intrinsics),
        token: None,
    };
    let payload: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let mut out = Vec::new();
    encode_depth_frame(&header, &payload, &mut out);
    out
}

struct Setup {
    bytes: Vec<u8>,
    settings: CloudSettings,
    with_background: CameraCloud,
    crop_only: CameraCloud,
    capsules: cellguard::geometry::RobotCapsules,
}

fn setup() -> Setup {
    let scenario = Scenario::builtin("reach_over_table").expect("scenario");
    let camera = scenario.cameras[0].clone();
    let renderer = DepthRenderer::new(&camera).with_background(&scenario);
    let person = renderer.render(&scenario, 6.0);
    let mut empty = scenario.clone();
    empty.people.clear();
    let calibration: Vec<u8> = renderer
        .render(&empty, 0.0)
        .iter()
        .flat_map(|d| d.to_le_bytes())
        .collect();
    let (w, h) = camera.depth_size;
    let background = Background::learn(w, h, [calibration.as_slice()], 40);
    let settings = CloudSettings {
        crop: Aabb {
            min: [-3.0, -3.0, 0.05],
            max: [3.0, 3.0, 2.5],
        },
        static_boxes: vec![Aabb {
            min: [-0.6, -1.1, 0.0],
            max: [0.6, -0.5, 0.8],
        }],
        box_margin_m: 0.02,
        voxel_m: 0.03,
        min_neighbors: 8,
        self_filter_margin_m: 0.05,
    };
    let model = RobotModel::by_name("ur10").expect("ur10");
    let capsules = robot_capsules(
        &model,
        &RobotGeometry::example_ur10(),
        &[0.0, -1.2, 1.0, -1.4, -1.57, 0.0],
    );
    Setup {
        bytes: frame_bytes(&person, &camera),
        with_background: CameraCloud::new(camera.pose, PixelCentre::HalfPixel, Some(background)),
        crop_only: CameraCloud::new(camera.pose, PixelCentre::HalfPixel, None),
        settings,
        capsules,
    }
}

fn run(s: &Setup, cloud: &mut CameraCloud) -> Option<f64> {
    let (frame, _) = decode_depth_frame(&s.bytes, 8 << 20).ok()??;
    let points = cloud.process(&s.settings, &frame).ok()?;
    self_filter_and_separation(&points, &s.capsules, s.settings.self_filter_margin_m)
        .map(|c| c.distance_m)
}

/// The free-space range image of the same frame (`[cameras.depth] clears_ghosts`), built in
/// addition to the point cloud.
fn range(s: &Setup, cloud: &mut CameraCloud) -> Option<usize> {
    let (frame, _) = decode_depth_frame(&s.bytes, 8 << 20).ok()??;
    cloud
        .range_image(&s.settings, &frame)
        .map(|i| i.nearest_mm.len())
}

fn bench(c: &mut Criterion) {
    let s = setup();
    let mut bg = s.with_background.clone();
    let d = run(&s, &mut bg);
    assert!(d.is_some(), "the person must be seen");
    c.bench_function("depth_512x424_to_separation_background", |b| {
        b.iter(|| run(black_box(&s), &mut bg))
    });
    let mut crop = s.crop_only.clone();
    c.bench_function("depth_512x424_to_separation_crop_and_boxes", |b| {
        b.iter(|| run(black_box(&s), &mut crop))
    });
    let mut ranged = s.crop_only.clone();
    assert_eq!(range(&s, &mut ranged), Some(32 * 26));
    c.bench_function("depth_512x424_range_image", |b| {
        b.iter(|| range(black_box(&s), &mut ranged))
    });
    // Median and p99 over 1000 single runs (criterion reports means and medians of batches).
    for (name, cloud) in [
        ("background", s.with_background.clone()),
        ("crop_and_boxes", s.crop_only.clone()),
    ] {
        let mut cloud = cloud;
        let mut times: Vec<f64> = (0..1000)
            .map(|_| {
                let t = Instant::now();
                black_box(run(&s, &mut cloud));
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        times.sort_by(f64::total_cmp);
        let _ = writeln!(
            std::io::stdout().lock(),
            "depth_512x424_to_separation_{name}: median {:.3} ms, p99 {:.3} ms, separation {:?} m",
            times[500],
            times[990],
            d
        );
    }
    let mut times: Vec<f64> = (0..1000)
        .map(|_| {
            let t = Instant::now();
            black_box(range(&s, &mut ranged));
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let _ = writeln!(
        std::io::stdout().lock(),
        "depth_512x424_range_image: median {:.3} ms, p99 {:.3} ms",
        times[500],
        times[990],
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
