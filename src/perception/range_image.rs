//! Free-space evidence from a depth frame: a coarse range image, per cell of
//! [`CELL_PX`]×[`CELL_PX`] pixels the nearest return over every pixel of the cell.
//!
//! The point cloud the core receives is foreground only (background removed here, the robot
//! removed in the core), so an empty region there cannot tell free space from space the arm or
//! a fixture occludes. This image keeps what the cloud drops: every valid return counts,
//! background, fixtures, the robot and points outside the crop volume included, because each
//! of them blocks the view of what lies behind it. The core's ghost rule "a depth camera sees
//! the region free" (`core::free_space`) needs every ray through a region to return beyond it.
//!
//! Per cell, [`RangeImage::nearest_mm`] holds:
//! - [`UNKNOWN`] (0) when any pixel of the cell has no return (0 = too near, too far, or an
//!   absorbing surface such as dark clothes): that ray may have stopped anywhere;
//! - otherwise the smallest depth along the optical axis (mm, rounded down) over the pixels
//!   whose return is at or above the floor clip [`RangeImage::floor_clip_m`] (world z);
//! - [`ONLY_FLOOR`] (`u16::MAX`) when every pixel of the cell returned from below the floor
//!   clip. A floor return means that the ray crossed everything above the floor in front of it
//!   unobstructed, and behind its return the ray is under the floor, so it blocks nothing. What
//!   lies lower than the clip (a foot, something flat on the floor) is not seen.
//!
//! The floor clip is the bottom of the cell volume (`[sensors.pointcloud] crop_min_m` z, set
//! just above the floor: the point cloud drops what is below it too), but never above
//! [`MAX_FLOOR_CLIP_M`] ([`floor_clip`]): a crop that cuts higher must not hide a crouching
//! person from this evidence. A crop bottom below the floor makes the floor block (no ghost
//! is ever seen free: the safe direction).
//!
//! Cells are the image's whole 16-pixel tiles; the partial tiles at the right and bottom edges
//! are left out, so every cell is covered by pixels. Coarse intrinsics map a camera-frame point
//! to cell coordinates: cell column `floor(fx · X / Z + cx)`, row `floor(fy · Y / Z + cy)`,
//! which is the cell of the pixel whose ray passes through that point (either pixel-centre
//! convention). Depth images only: the `xyz_f32le_m` encoding carries no pixel grid, so a
//! missing return cannot be told from free space and no range image is made.

use serde::{Deserialize, Serialize};

use crate::protocol::sensor::{DepthEncoding, DepthFrame, Intrinsics};

use super::depth::{PixelCentre, RayTable};
use super::extrinsics::Extrinsics;

/// Pixels per cell side.
pub const CELL_PX: u32 = 16;

/// The highest floor clip (world z, m): returns at least this high always block.
pub const MAX_FLOOR_CLIP_M: f64 = 0.10;

/// The floor clip for a cell volume whose bottom is at world z `crop_bottom_m`.
pub fn floor_clip(crop_bottom_m: f64) -> f64 {
    if crop_bottom_m.is_nan() {
        return f64::NEG_INFINITY;
    }
    crop_bottom_m.min(MAX_FLOOR_CLIP_M)
}

/// A cell with a pixel that returned nothing.
pub const UNKNOWN: u16 = 0;

/// A cell whose every pixel returned from below the floor clip.
pub const ONLY_FLOOR: u16 = u16::MAX;

/// A coarse range image with the camera's pose, as the core receives it (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeImage {
    /// Camera-to-world rotation, row-major (`p_world = R · p_camera + t`).
    pub rotation: [[f64; 3]; 3],
    /// Camera-to-world translation, m.
    pub translation: [f64; 3],
    /// Coarse focal length in x, cells.
    pub fx: f64,
    /// Coarse focal length in y, cells.
    pub fy: f64,
    /// Coarse principal point x, cells.
    pub cx: f64,
    /// Coarse principal point y, cells.
    pub cy: f64,
    /// Cells per row.
    pub cols: u32,
    /// Rows of cells.
    pub rows: u32,
    /// Returns lower than this (world z, m) did not block ([`floor_clip`]).
    pub floor_clip_m: f64,
    /// Per cell, row-major: [`UNKNOWN`], the nearest blocking depth (mm), or [`ONLY_FLOOR`].
    pub nearest_mm: Vec<u16>,
}

impl RangeImage {
    /// The range image of a `u16le_mm` or `f32le_mm` frame whose rays are `rays`, seen from
    /// `pose`, with returns below world z `floor_clip_m` not blocking; `None` for other
    /// encodings or an image smaller than one cell. Missing payload pixels are no return.
    pub fn from_depth(
        rays: &RayTable,
        encoding: DepthEncoding,
        payload: &[u8],
        pose: &Extrinsics,
        floor_clip_m: f64,
    ) -> Option<RangeImage> {
        let (cols, rows) = (rays.width() / CELL_PX, rays.height() / CELL_PX);
        if cols == 0 || rows == 0 {
            return None;
        }
        let bytes = match encoding {
            DepthEncoding::U16leMm => 2,
            DepthEncoding::F32leMm => 4,
            DepthEncoding::XyzF32leM => return None,
        };
        let m = pose.camera_to_world.to_homogeneous();
        let rotation: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        let translation = [m[(0, 3)], m[(1, 3)], m[(2, 3)]];
        let (z_row, z_t) = (rotation[2], translation[2]);
        let mut nearest = vec![ONLY_FLOOR; cols as usize * rows as usize];
        let mut unknown = vec![false; nearest.len()];
        let width = rays.width() as usize;
        let used_w = (cols * CELL_PX) as usize;
        let used_h = (rows * CELL_PX) as usize;
        for v in 0..used_h {
            let row_cell = (v / CELL_PX as usize) * cols as usize;
            for u in 0..used_w {
                let i = v * width + u;
                let cell = row_cell + u / CELL_PX as usize;
                let px = payload.get(i * bytes..(i + 1) * bytes);
                let mm = match (px, encoding) {
                    (Some(p), DepthEncoding::U16leMm) => {
                        let mm = u16::from_le_bytes([p[0], p[1]]);
                        (mm != 0).then_some(f64::from(mm))
                    }
                    (Some(p), _) => {
                        let mm = f32::from_le_bytes([p[0], p[1], p[2], p[3]]);
                        (mm.is_finite() && mm > 1.0).then_some(f64::from(mm))
                    }
                    (None, _) => None,
                };
                let Some(mm) = mm else {
                    unknown[cell] = true;
                    continue;
                };
                let Some(ray) = rays.rays().get(i) else {
                    unknown[cell] = true;
                    continue;
                };
                let z = mm * 1e-3;
                let c = [f64::from(ray[0]) * z, f64::from(ray[1]) * z, z];
                let world_z = z_row[0] * c[0] + z_row[1] * c[1] + z_row[2] * c[2] + z_t;
                if world_z < floor_clip_m {
                    continue;
                }
                // Rounded down (never beyond the return), and never the floor marker.
                let d = mm.floor().clamp(1.0, f64::from(ONLY_FLOOR - 1)) as u16;
                if d < nearest[cell] {
                    nearest[cell] = d;
                }
            }
        }
        for (n, u) in nearest.iter_mut().zip(&unknown) {
            if *u {
                *n = UNKNOWN;
            }
        }
        let k = rays.intrinsics();
        let s = f64::from(CELL_PX);
        // Pixel u's ray meets the image plane at fx · X / Z + cx = u + 0.5 (half-pixel) or u
        // (integer); its cell is u / CELL_PX.
        let shift = match rays.centre() {
            PixelCentre::HalfPixel => 0.0,
            PixelCentre::Integer => 0.5,
        };
        Some(RangeImage {
            rotation,
            translation,
            fx: k.fx / s,
            fy: k.fy / s,
            cx: (k.cx + shift) / s,
            cy: (k.cy + shift) / s,
            cols,
            rows,
            floor_clip_m,
            nearest_mm: nearest,
        })
    }

    /// The range image of a depth frame (see [`RangeImage::from_depth`]).
    pub fn from_frame(
        rays: &RayTable,
        frame: &DepthFrame<'_>,
        pose: &Extrinsics,
        floor_clip_m: f64,
    ) -> Option<RangeImage> {
        Self::from_depth(
            rays,
            frame.header.encoding?,
            frame.payload,
            pose,
            floor_clip_m,
        )
    }

    /// A range image of `cols` × `rows` cells with coarse intrinsics `k` (in cells), seen from
    /// `pose`, every cell holding `value`, floor clip [`MAX_FLOOR_CLIP_M`] (synthetic evidence
    /// for scenarios and tests; add returns with [`RangeImage::add_return`]).
    pub fn filled(pose: &Extrinsics, k: &Intrinsics, cols: u32, rows: u32, value: u16) -> Self {
        let m = pose.camera_to_world.to_homogeneous();
        RangeImage {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            translation: [m[(0, 3)], m[(1, 3)], m[(2, 3)]],
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            cols,
            rows,
            floor_clip_m: MAX_FLOOR_CLIP_M,
            nearest_mm: vec![value; cols as usize * rows as usize],
        }
    }

    /// Records a return from world point `p` as a frame would: its cell's nearest depth
    /// becomes at most its depth (an unknown cell stays unknown; a point below the floor clip,
    /// behind the camera or outside the image changes nothing).
    pub fn add_return(&mut self, p: [f64; 3]) {
        if p[2].is_nan() || p[2] < self.floor_clip_m {
            return;
        }
        let c = self.to_camera(p);
        let Some((col, row)) = self.cell_of(c) else {
            return;
        };
        let d = (c[2] * 1e3).floor().clamp(1.0, f64::from(ONLY_FLOOR - 1)) as u16;
        let i = row as usize * self.cols as usize + col as usize;
        if let Some(n) = self.nearest_mm.get_mut(i)
            && *n != UNKNOWN
        {
            *n = (*n).min(d);
        }
    }

    /// The cell `(col, row)` of a camera-frame point in front of the camera, if inside.
    pub fn cell_of(&self, c: [f64; 3]) -> Option<(u32, u32)> {
        if c[2].is_nan() || c[2] <= 0.0 {
            return None;
        }
        let u = (self.fx * c[0] / c[2] + self.cx).floor();
        let v = (self.fy * c[1] / c[2] + self.cy).floor();
        let inside = u >= 0.0 && v >= 0.0 && u < f64::from(self.cols) && v < f64::from(self.rows);
        inside.then_some((u as u32, v as u32))
    }

    /// World point to the camera frame (`R^T (p - t)`).
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [
            p[0] - self.translation[0],
            p[1] - self.translation[1],
            p[2] - self.translation[2],
        ];
        let r = &self.rotation;
        std::array::from_fn(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2])
    }

    /// The value of cell `(col, row)`.
    pub fn at(&self, col: u32, row: u32) -> Option<u16> {
        if col >= self.cols {
            return None;
        }
        let i = row as usize * self.cols as usize + col as usize;
        self.nearest_mm.get(i).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics {
        fx: 365.46,
        fy: 365.46,
        cx: 254.88,
        cy: 205.40,
    };

    /// A camera 1 m above the floor looking along world +x (camera x = world -y, y = -z).
    fn pose() -> Extrinsics {
        Extrinsics::from_euler_xyz_deg([0.0, 0.0, 1.0], 0.0, 90.0, -90.0)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn image(depth: impl Fn(u32, u32) -> u16) -> Vec<u8> {
        let mut out = Vec::new();
        for v in 0..424 {
            for u in 0..512 {
                out.extend_from_slice(&depth(u, v).to_le_bytes());
            }
        }
        out
    }

    fn build(payload: &[u8], centre: PixelCentre) -> RangeImage {
        let rays = RayTable::with_centre(512, 424, &K, centre);
        RangeImage::from_depth(&rays, DepthEncoding::U16leMm, payload, &pose(), 0.1)
            .unwrap_or_else(|| panic!("a range image"))
    }

    #[test]
    fn the_pose_looks_along_x() {
        let p = pose();
        let w = p.to_world([0.0, 0.0, 2.0]);
        assert!((w[0] - 2.0).abs() < 1e-9 && w[1].abs() < 1e-9 && (w[2] - 1.0).abs() < 1e-9);
        let w = p.to_world([0.0, 1.0, 2.0]);
        assert!((w[2] - 0.0).abs() < 1e-9, "camera y is world down: {w:?}");
    }

    #[test]
    fn a_wall_far_away_is_its_depth_and_the_grid_drops_partial_tiles() {
        let img = build(&image(|_, _| 3000), PixelCentre::HalfPixel);
        assert_eq!((img.cols, img.rows), (32, 26));
        // The lower rows look at the floor 1 m below the camera: a wall at 3 m depth seen
        // through them is below the floor clip there only where its return is that low.
        let top = img.at(16, 0).unwrap_or(0);
        assert_eq!(top, 3000);
    }

    #[test]
    fn a_pixel_without_a_return_makes_its_cell_unknown() {
        let img = build(
            &image(|u, v| if (u, v) == (100, 50) { 0 } else { 3000 }),
            PixelCentre::HalfPixel,
        );
        assert_eq!(img.at(100 / 16, 50 / 16), Some(UNKNOWN));
        assert_eq!(img.at(100 / 16 + 1, 50 / 16), Some(3000));
        // A short payload: the missing pixels are no return.
        let rays = RayTable::new(512, 424, &K);
        let short =
            RangeImage::from_depth(&rays, DepthEncoding::U16leMm, &[0xb8, 0x0b], &pose(), 0.1)
                .unwrap_or_else(|| panic!("a range image"));
        assert!(short.nearest_mm.iter().all(|&n| n == UNKNOWN));
    }

    #[test]
    fn floor_returns_do_not_block() {
        // Every pixel returns from the floor (world z = 0) where its ray meets it, and from a
        // wall at 3 m where it does not look down.
        let rays = RayTable::new(512, 424, &K);
        let depth = |u: u32, v: u32| -> u16 {
            let ray = rays.rays()[(v * 512 + u) as usize];
            // Camera y is world down: the ray drops 1 m at depth 1 / ray.y.
            if ray[1] > 0.0 && 1.0 / ray[1] < 3.0 {
                (1000.0 / ray[1]).floor() as u16
            } else {
                3000
            }
        };
        let img = build(&image(depth), PixelCentre::HalfPixel);
        let bottom = img.at(16, img.rows - 1).unwrap_or(0);
        assert_eq!(bottom, ONLY_FLOOR, "the floor is no obstacle");
        // A box 0.3 m high on the floor in the bottom rows blocks.
        let boxed = |u: u32, v: u32| {
            if v >= 400 && u < 40 {
                1500
            } else {
                depth(u, v)
            }
        };
        let img = build(&image(boxed), PixelCentre::HalfPixel);
        let v = img.at(0, img.rows - 1).unwrap_or(0);
        assert_eq!(v, 1500, "a return above the floor clip blocks");
    }

    #[test]
    fn the_floor_clip_is_the_crop_bottom_but_never_above_ten_centimetres() {
        assert_eq!(floor_clip(0.05), 0.05);
        assert_eq!(floor_clip(0.5), MAX_FLOOR_CLIP_M);
        // A world frame on a pedestal: the floor is 0.8 m below z = 0.
        assert_eq!(floor_clip(-0.75), -0.75);
        assert_eq!(floor_clip(f64::NAN), f64::NEG_INFINITY);
        // A crop bottom below the floor: the floor blocks.
        let rays = RayTable::new(512, 424, &K);
        let floor = |u: u32, v: u32| -> u16 {
            let ray = rays.rays()[(v * 512 + u) as usize];
            if ray[1] > 0.2 {
                (1000.0 / ray[1]).floor() as u16
            } else {
                3000
            }
        };
        let img =
            RangeImage::from_depth(&rays, DepthEncoding::U16leMm, &image(floor), &pose(), -0.5)
                .unwrap_or_else(|| panic!("a range image"));
        let bottom = img.at(16, img.rows - 1).unwrap_or(ONLY_FLOOR);
        assert!(bottom < ONLY_FLOOR && bottom > 1000, "{bottom}");
    }

    #[test]
    fn a_return_in_front_blocks_whatever_it_is() {
        // The background, a fixture or the robot: a near return is the cell's value whatever
        // the point cloud would make of it.
        let img = build(
            &image(|u, v| if (u, v) == (300, 100) { 800 } else { 3000 }),
            PixelCentre::HalfPixel,
        );
        assert_eq!(img.at(300 / 16, 100 / 16), Some(800));
    }

    #[test]
    fn the_coarse_intrinsics_put_a_pixels_point_in_its_cell() {
        for centre in [PixelCentre::HalfPixel, PixelCentre::Integer] {
            let rays = RayTable::with_centre(512, 424, &K, centre);
            let img = build(&image(|_, _| 2000), centre);
            for (u, v) in [(0, 0), (15, 15), (16, 16), (255, 200), (511, 415), (17, 31)] {
                let ray = rays.rays()[(v * 512 + u) as usize];
                let c = [f64::from(ray[0]) * 2.0, f64::from(ray[1]) * 2.0, 2.0];
                let want = (u / 16 < img.cols && v / 16 < img.rows).then_some((u / 16, v / 16));
                assert_eq!(img.cell_of(c), want, "pixel ({u}, {v}) {centre:?}");
            }
            // And the pose round-trips.
            let w = pose().to_world([0.3, -0.2, 2.0]);
            let c = img.to_camera(w);
            assert!((c[0] - 0.3).abs() < 1e-9 && (c[1] + 0.2).abs() < 1e-9);
        }
    }

    #[test]
    fn point_lists_make_no_range_image() {
        let rays = RayTable::new(512, 424, &K);
        assert!(
            RangeImage::from_depth(&rays, DepthEncoding::XyzF32leM, &[], &pose(), 0.1).is_none()
        );
        let tiny = RayTable::new(8, 8, &K);
        assert!(
            RangeImage::from_depth(&tiny, DepthEncoding::U16leMm, &[0; 128], &pose(), 0.1)
                .is_none()
        );
    }
}
