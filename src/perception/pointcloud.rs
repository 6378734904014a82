//! The point-cloud pipeline: depth image → camera-frame points (ray table) → world frame →
//! crop to the cell volume → static background removal → voxel grid with an outlier guard;
//! and, in the core with the latest robot state, the robot self-filter and the separation.
//!
//! Invariants:
//! - Background removal only removes what is *at* a background surface: a pixel is
//!   background when its depth is within the tolerance of (or beyond) the depth learnt from
//!   calibration frames, and a point is a fixture when it lies inside a configured static box
//!   (plus a margin). Nothing removes the space above or in front of a fixture, so a hand
//!   reaching over a table stays visible (the thesis's column filter would hide it).
//! - The outlier guard drops a voxel only when its 3×3×3 neighbourhood holds fewer than
//!   `min_neighbors` points: a lone noisy pixel cannot stop the cell, while anything the size
//!   of a hand at working range covers hundreds of pixels and passes.
//! - Each surviving voxel is reported by the centroid of its points; the position error is at
//!   most half a voxel diagonal (`voxel_m * sqrt(3) / 2`), to be covered by the separation
//!   margins (`docs/cameras.md`).

use crate::geometry::{ClosestPoint, RobotCapsules, points_separation};
use crate::protocol::sensor::{DecodeError, DepthEncoding, DepthFrame, RejectReason};

use super::depth::{PixelCentre, RayTable};
use super::extrinsics::Extrinsics;
use super::range_image::{RangeImage, floor_clip};

/// An axis-aligned box in the world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: [f32; 3],
    /// Maximum corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// Whether `p` is inside the box grown by `margin`.
    pub fn contains(&self, p: [f32; 3], margin: f32) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] - margin && p[k] <= self.max[k] + margin)
    }
}

/// Cell-wide point-cloud settings (validated `[sensors.pointcloud]`).
#[derive(Debug, Clone, PartialEq)]
pub struct CloudSettings {
    /// The cell volume; points outside are dropped.
    pub crop: Aabb,
    /// Static fixtures (tables, fences); points inside (plus `box_margin_m`) are dropped.
    pub static_boxes: Vec<Aabb>,
    /// Margin around the static boxes, metres.
    pub box_margin_m: f32,
    /// Voxel edge, metres.
    pub voxel_m: f32,
    /// Outlier guard: points required in a voxel's 3×3×3 neighbourhood.
    pub min_neighbors: u32,
    /// Robot self-filter margin, metres (applied by the core).
    pub self_filter_margin_m: f64,
}

/// A per-pixel background depth learnt from calibration frames of the empty cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Background {
    width: u32,
    height: u32,
    /// Nearest valid depth seen per pixel, mm; 0 = never measured (everything is foreground).
    depth_mm: Vec<u16>,
    tolerance_mm: u16,
}

impl Background {
    /// Learns from `u16le_mm` frames of the empty cell: per pixel the nearest valid depth
    /// (so sensor noise in the calibration cannot push the background behind a person).
    pub fn learn<'a>(
        width: u32,
        height: u32,
        frames: impl IntoIterator<Item = &'a [u8]>,
        tolerance_mm: u16,
    ) -> Background {
        let n = width as usize * height as usize;
        let mut depth_mm = vec![0u16; n];
        for frame in frames {
            for (d, px) in depth_mm.iter_mut().zip(frame.chunks_exact(2)) {
                let mm = u16::from_le_bytes([px[0], px[1]]);
                if mm != 0 && (*d == 0 || mm < *d) {
                    *d = mm;
                }
            }
        }
        Background {
            width,
            height,
            depth_mm,
            tolerance_mm,
        }
    }

    /// Image size it was learnt for.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Whether pixel `i` at depth `mm` is the background surface (or behind it).
    #[inline]
    pub fn is_background(&self, i: usize, mm: u16) -> bool {
        match self.depth_mm.get(i) {
            Some(&bg) if bg != 0 => u32::from(mm) + u32::from(self.tolerance_mm) >= u32::from(bg),
            _ => false,
        }
    }
}

/// Per-camera state of the pipeline: its pose, pixel convention, background and the ray
/// table for the intrinsics last seen.
#[derive(Debug, Clone)]
pub struct CameraCloud {
    extrinsics: Extrinsics,
    centre: PixelCentre,
    background: Option<Background>,
    rays: Option<RayTable>,
    scratch: Vec<(u64, [f32; 3])>,
}

impl CameraCloud {
    /// A camera's pipeline state.
    pub fn new(
        extrinsics: Extrinsics,
        centre: PixelCentre,
        background: Option<Background>,
    ) -> Self {
        CameraCloud {
            extrinsics,
            centre,
            background,
            rays: None,
            scratch: Vec::new(),
        }
    }

    /// Depth frame → world-frame points, cropped, background removed, voxelised and guarded.
    pub fn process(
        &mut self,
        settings: &CloudSettings,
        frame: &DepthFrame<'_>,
    ) -> Result<Vec<[f32; 3]>, DecodeError> {
        let h = &frame.header;
        let reject = |detail: &str| DecodeError {
            reason: RejectReason::BadDepthHeader,
            camera_id: Some(h.camera_id.clone()),
            detail: detail.to_owned(),
        };
        let m = self.extrinsics.camera_to_world.to_homogeneous();
        let r: [[f32; 4]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
        let to_world = |p: [f32; 3]| -> [f32; 3] {
            std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + r[i][3])
        };
        self.scratch.clear();
        let keep = |p: [f32; 3]| {
            settings.crop.contains(p, 0.0)
                && !settings
                    .static_boxes
                    .iter()
                    .any(|b| b.contains(p, settings.box_margin_m))
        };
        let inv_voxel = 1.0 / settings.voxel_m;
        let push = |scratch: &mut Vec<(u64, [f32; 3])>, p: [f32; 3]| {
            if keep(p) {
                scratch.push((voxel_key(p, inv_voxel), p));
            }
        };
        match h.encoding {
            Some(DepthEncoding::XyzF32leM) => {
                for px in frame.payload.chunks_exact(12) {
                    let c: [f32; 3] = std::array::from_fn(|k| {
                        f32::from_le_bytes([px[4 * k], px[4 * k + 1], px[4 * k + 2], px[4 * k + 3]])
                    });
                    if c.iter().all(|v| v.is_finite()) && c[2] > 0.0 {
                        push(&mut self.scratch, to_world(c));
                    }
                }
            }
            Some(encoding) => {
                let Some(k) = h.intrinsics else {
                    return Err(reject("no intrinsics"));
                };
                if !self
                    .rays
                    .as_ref()
                    .is_some_and(|t| t.matches(h.width, h.height, &k))
                {
                    self.rays = Some(RayTable::with_centre(h.width, h.height, &k, self.centre));
                }
                let background = self
                    .background
                    .as_ref()
                    .filter(|b| b.size() == (h.width, h.height));
                if self.background.is_some() && background.is_none() {
                    return Err(reject("image size differs from the background calibration"));
                }
                let Some(rays) = self.rays.as_ref() else {
                    return Err(reject("no ray table"));
                };
                let scratch = &mut self.scratch;
                if encoding == DepthEncoding::U16leMm {
                    for (i, (ray, px)) in rays
                        .rays()
                        .iter()
                        .zip(frame.payload.chunks_exact(2))
                        .enumerate()
                    {
                        let mm = u16::from_le_bytes([px[0], px[1]]);
                        if mm == 0 || background.is_some_and(|b| b.is_background(i, mm)) {
                            continue;
                        }
                        let z = f32::from(mm) * 1e-3;
                        push(scratch, to_world([ray[0] * z, ray[1] * z, z]));
                    }
                } else {
                    for (i, (ray, px)) in rays
                        .rays()
                        .iter()
                        .zip(frame.payload.chunks_exact(4))
                        .enumerate()
                    {
                        let mm = f32::from_le_bytes([px[0], px[1], px[2], px[3]]);
                        if !(mm.is_finite() && mm > 1.0) {
                            continue;
                        }
                        let mm_u16 = mm.min(65535.0) as u16;
                        if background.is_some_and(|b| b.is_background(i, mm_u16)) {
                            continue;
                        }
                        let z = mm * 1e-3;
                        push(scratch, to_world([ray[0] * z, ray[1] * z, z]));
                    }
                }
            }
            None => return Err(reject("no encoding")),
        }
        Ok(voxel_guard(&mut self.scratch, settings.min_neighbors))
    }
}

impl CameraCloud {
    /// The frame's coarse range image (free-space evidence, `range_image.rs`), seen from this
    /// camera's pose, its floor clip from the cell volume's bottom; `None` for point-list
    /// frames, frames without intrinsics and frames the ray table cannot describe.
    pub fn range_image(
        &mut self,
        settings: &CloudSettings,
        frame: &DepthFrame<'_>,
    ) -> Option<RangeImage> {
        let h = &frame.header;
        let k = h.intrinsics?;
        if !self
            .rays
            .as_ref()
            .is_some_and(|t| t.matches(h.width, h.height, &k))
        {
            self.rays = Some(RayTable::with_centre(h.width, h.height, &k, self.centre));
        }
        let clip = floor_clip(f64::from(settings.crop.min[2]));
        RangeImage::from_frame(self.rays.as_ref()?, frame, &self.extrinsics, clip)
    }
}

const VOXEL_BIAS: i64 = 1 << 20;

/// Packs a voxel index (21 bits per axis, biased) into a sortable key.
fn voxel_key(p: [f32; 3], inv_voxel: f32) -> u64 {
    let idx = |v: f32| -> u64 {
        let i = (v * inv_voxel).floor() as i64 + VOXEL_BIAS;
        i.clamp(0, (1 << 21) - 1) as u64
    };
    (idx(p[0]) << 42) | (idx(p[1]) << 21) | idx(p[2])
}

fn neighbour_key(key: u64, d: [i64; 3]) -> Option<u64> {
    let parts = [
        (key >> 42) & 0x1f_ffff,
        (key >> 21) & 0x1f_ffff,
        key & 0x1f_ffff,
    ];
    let mut out = 0u64;
    for k in 0..3 {
        let v = parts[k] as i64 + d[k];
        if !(0..(1 << 21)).contains(&v) {
            return None;
        }
        out = (out << 21) | v as u64;
    }
    Some(out)
}

/// Sorts points by voxel, keeps voxels whose 3×3×3 neighbourhood holds at least
/// `min_neighbors` points, and returns one centroid per kept voxel (in key order, so the
/// output does not depend on the pixel order).
fn voxel_guard(points: &mut [(u64, [f32; 3])], min_neighbors: u32) -> Vec<[f32; 3]> {
    points.sort_unstable_by_key(|(k, _)| *k);
    // Unique voxels with their point counts and centroids.
    let mut voxels: Vec<(u64, u32, [f32; 3])> = Vec::new();
    for (key, p) in points.iter() {
        match voxels.last_mut() {
            Some((k, n, sum)) if k == key => {
                *n += 1;
                for i in 0..3 {
                    sum[i] += p[i];
                }
            }
            _ => voxels.push((*key, 1, *p)),
        }
    }
    let count_at = |key: u64| -> u32 {
        voxels
            .binary_search_by_key(&key, |(k, _, _)| *k)
            .map_or(0, |i| voxels[i].1)
    };
    let mut out = Vec::with_capacity(voxels.len());
    for &(key, n, sum) in &voxels {
        let mut total = n;
        'outer: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if total >= min_neighbors {
                        break 'outer;
                    }
                    if (dx, dy, dz) == (0, 0, 0) {
                        continue;
                    }
                    if let Some(nk) = neighbour_key(key, [dx, dy, dz]) {
                        total += count_at(nk);
                    }
                }
            }
        }
        if total >= min_neighbors {
            let inv = 1.0 / n as f32;
            out.push([sum[0] * inv, sum[1] * inv, sum[2] * inv]);
        }
    }
    out
}

/// The robot self-filter and the separation, as the core applies them with its latest robot
/// state: points within `margin_m` of a robot capsule's surface are the robot itself and are
/// dropped; the closest of the rest is returned. `None` when no point remains.
pub fn self_filter_and_separation(
    points: &[[f32; 3]],
    robot: &RobotCapsules,
    margin_m: f64,
) -> Option<ClosestPoint> {
    let remaining: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|p| {
            let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
            robot.signed_distance(x).is_none_or(|(d, _)| d >= margin_m)
        })
        .collect();
    points_separation(robot, &remaining)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{LinkCapsule, RobotLink};
    use crate::protocol::sensor::{DepthHeader, Intrinsics};

    fn settings() -> CloudSettings {
        CloudSettings {
            crop: Aabb {
                min: [-3.0, -3.0, 0.05],
                max: [3.0, 3.0, 2.5],
            },
            static_boxes: vec![Aabb {
                min: [-0.5, 0.5, 0.0],
                max: [0.5, 1.0, 0.8],
            }],
            box_margin_m: 0.02,
            voxel_m: 0.03,
            min_neighbors: 8,
            self_filter_margin_m: 0.05,
        }
    }

    /// A camera 3 m above the origin looking straight down (optical z = world -z).
    fn top_camera() -> CameraCloud {
        let e = Extrinsics::from_euler_xyz_deg([0.0, 0.0, 3.0], 180.0, 0.0, 0.0).unwrap();
        CameraCloud::new(e, PixelCentre::HalfPixel, None)
    }

    const K: Intrinsics = Intrinsics {
        fx: 365.46,
        fy: 365.46,
        cx: 256.0,
        cy: 212.0,
    };

    fn frame(depth: &[u16]) -> (DepthHeader, Vec<u8>) {
        let header = DepthHeader {
            v: 1,
            kind: "depth".into(),
            camera_id: "cam0".into(),
            seq: 1,
            t_capture_ns: 0,
            width: 512,
            height: 424,
            encoding: Some(DepthEncoding::U16leMm),
            intrinsics: Some(K),
            token: None,
        };
        (header, depth.iter().flat_map(|d| d.to_le_bytes()).collect())
    }

    /// Floor at 3 m everywhere, a 20x20-pixel object at 1.5 m (world z 1.5) in the middle,
    /// and one noisy pixel at 1.0 m.
    fn scene() -> Vec<u16> {
        let mut d = vec![3000u16; 512 * 424];
        for v in 202..222 {
            for u in 246..266 {
                d[v * 512 + u] = 1500;
            }
        }
        d[10 * 512 + 10] = 1000;
        d
    }

    #[test]
    fn crop_removes_the_floor_and_the_guard_removes_a_lone_pixel() {
        let (header, payload) = frame(&scene());
        let pts = top_camera()
            .process(
                &settings(),
                &DepthFrame {
                    header,
                    payload: &payload,
                },
            )
            .unwrap();
        assert!(!pts.is_empty());
        // Only the object remains: every point at world z ~ 1.5, near the middle.
        for p in &pts {
            assert!((p[2] - 1.5).abs() < 0.03, "{p:?}");
            assert!(p[0].abs() < 0.1 && p[1].abs() < 0.1, "{p:?}");
        }
    }

    #[test]
    fn background_removes_what_was_there_and_keeps_what_is_in_front() {
        let mut calib = vec![3000u16; 512 * 424];
        for v in 202..222 {
            for u in 246..266 {
                calib[v * 512 + u] = 1500;
            }
        }
        let calib_bytes: Vec<u8> = calib.iter().flat_map(|d| d.to_le_bytes()).collect();
        let bg = Background::learn(512, 424, [calib_bytes.as_slice()], 40);
        let e = Extrinsics::from_euler_xyz_deg([0.0, 0.0, 3.0], 180.0, 0.0, 0.0).unwrap();
        let mut cam = CameraCloud::new(e, PixelCentre::HalfPixel, Some(bg));
        let mut s = settings();
        s.crop.min[2] = -1.0; // keep the floor in the crop: only the background may remove it
        let (header, payload) = frame(&scene());
        let pts = cam
            .process(
                &s,
                &DepthFrame {
                    header: header.clone(),
                    payload: &payload,
                },
            )
            .unwrap();
        assert!(pts.is_empty(), "background survived: {} points", pts.len());
        // A hand 30 cm above the object (reaching over it) is kept.
        let mut d = scene();
        for v in 205..215 {
            for u in 250..260 {
                d[v * 512 + u] = 1200;
            }
        }
        let (header, payload) = frame(&d);
        let pts = cam
            .process(
                &s,
                &DepthFrame {
                    header,
                    payload: &payload,
                },
            )
            .unwrap();
        assert!(!pts.is_empty());
        assert!(pts.iter().all(|p| (p[2] - 1.8).abs() < 0.03), "{pts:?}");
    }

    #[test]
    fn static_boxes_hide_only_their_inside() {
        let mut s = settings();
        s.static_boxes = vec![Aabb {
            min: [-0.2, -0.2, 0.0],
            max: [0.2, 0.2, 1.5],
        }];
        let (header, payload) = frame(&scene());
        let mut cam = top_camera();
        let pts = cam
            .process(
                &s,
                &DepthFrame {
                    header: header.clone(),
                    payload: &payload,
                },
            )
            .unwrap();
        assert!(pts.is_empty(), "{pts:?}");
        // Lower the box top to 1.4 m: the object at 1.5 m is above it and stays visible.
        s.static_boxes[0].max[2] = 1.4;
        let pts = cam
            .process(
                &s,
                &DepthFrame {
                    header,
                    payload: &payload,
                },
            )
            .unwrap();
        assert!(!pts.is_empty());
    }

    #[test]
    fn self_filter_drops_the_robot_and_keeps_the_person() {
        let robot = RobotCapsules {
            links: vec![LinkCapsule {
                link: RobotLink::Forearm,
                a: [0.0, 0.0, 0.0],
                b: [0.0, 0.0, 1.0],
                radius: 0.1,
            }],
        };
        let points = [[0.12, 0.0, 0.5], [0.0, 0.6, 0.5]];
        let c = self_filter_and_separation(&points, &robot, 0.05).unwrap();
        assert!((c.distance_m - 0.5).abs() < 1e-6, "{c:?}");
        assert!(self_filter_and_separation(&points[..1], &robot, 0.05).is_none());
    }
}
