//! Depth deprojection: a per-pixel ray table from pinhole intrinsics, and depth images to
//! camera-frame points.
//!
//! Convention: pixel (u, v) with depth Z (metres along the optical axis) is the point
//! `X = (u + 0.5 - cx) / fx * Z`, `Y = (v + 0.5 - cy) / fy * Z`, `Z`. The `+ 0.5` is the
//! Kinect v2 / libfreenect2 pixel-centre convention (`Registration::getPointXYZ`), selected
//! with [`PixelCentre::HalfPixel`]; RealSense and OpenCV-calibrated sources put the centre of
//! pixel (0, 0) at (0, 0) and use [`PixelCentre::Integer`]. The image must be undistorted.

use crate::protocol::sensor::Intrinsics;

/// Where the centre of pixel (0, 0) is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PixelCentre {
    /// At (0.5, 0.5): Kinect v2 / libfreenect2.
    #[default]
    HalfPixel,
    /// At (0, 0): RealSense, OpenCV.
    Integer,
}

/// Unit-depth rays `((u + o - cx) / fx, (v + o - cy) / fy)` for every pixel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTable {
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
    centre: PixelCentre,
    rays: Vec<[f32; 2]>,
}

impl RayTable {
    /// The table for an image size and intrinsics, Kinect v2 convention.
    pub fn new(width: u32, height: u32, intrinsics: &Intrinsics) -> Self {
        Self::with_centre(width, height, intrinsics, PixelCentre::HalfPixel)
    }

    /// The table with an explicit pixel-centre convention.
    pub fn with_centre(
        width: u32,
        height: u32,
        intrinsics: &Intrinsics,
        centre: PixelCentre,
    ) -> Self {
        let offset = match centre {
            PixelCentre::HalfPixel => 0.5,
            PixelCentre::Integer => 0.0,
        };
        let mut rays = Vec::with_capacity(width as usize * height as usize);
        for v in 0..height {
            let y = (f64::from(v) + offset - intrinsics.cy) / intrinsics.fy;
            for u in 0..width {
                let x = (f64::from(u) + offset - intrinsics.cx) / intrinsics.fx;
                rays.push([x as f32, y as f32]);
            }
        }
        RayTable {
            width,
            height,
            intrinsics: *intrinsics,
            centre,
            rays,
        }
    }

    /// Whether this table was built for this image size and intrinsics.
    pub fn matches(&self, width: u32, height: u32, intrinsics: &Intrinsics) -> bool {
        self.width == width && self.height == height && self.intrinsics == *intrinsics
    }

    /// The intrinsics it was built for.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The pixel-centre convention.
    pub fn centre(&self) -> PixelCentre {
        self.centre
    }

    /// The rays, row-major.
    pub fn rays(&self) -> &[[f32; 2]] {
        &self.rays
    }

    /// Image width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Camera-frame points (metres) of a `u16le_mm` image; zero depth (no measurement) is
    /// skipped. `payload` must hold `width * height * 2` bytes (checked by the codec); extra
    /// pixels are ignored and missing ones are treated as no measurement.
    pub fn deproject_u16_mm(&self, payload: &[u8], out: &mut Vec<[f32; 3]>) {
        for (ray, px) in self.rays.iter().zip(payload.chunks_exact(2)) {
            let mm = u16::from_le_bytes([px[0], px[1]]);
            if mm == 0 {
                continue;
            }
            let z = f32::from(mm) * 1e-3;
            out.push([ray[0] * z, ray[1] * z, z]);
        }
    }

    /// Like [`RayTable::deproject_u16_mm`] for `f32le_mm` images; 0, negative and NaN depths
    /// are no measurement.
    pub fn deproject_f32_mm(&self, payload: &[u8], out: &mut Vec<[f32; 3]>) {
        for (ray, px) in self.rays.iter().zip(payload.chunks_exact(4)) {
            let mm = f32::from_le_bytes([px[0], px[1], px[2], px[3]]);
            if !(mm.is_finite() && mm > 1.0) {
                continue;
            }
            let z = mm * 1e-3;
            out.push([ray[0] * z, ray[1] * z, z]);
        }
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

    #[test]
    fn half_pixel_convention_matches_libfreenect2() {
        let t = RayTable::new(512, 424, &K);
        let r = t.rays()[10 * 512 + 20];
        assert!((f64::from(r[0]) - (20.5 - 254.88) / 365.46).abs() < 1e-6);
        assert!((f64::from(r[1]) - (10.5 - 205.40) / 365.46).abs() < 1e-6);
        let i = RayTable::with_centre(512, 424, &K, PixelCentre::Integer);
        assert!((f64::from(i.rays()[20][0]) - (20.0 - 254.88) / 365.46).abs() < 1e-6);
        assert!(t.matches(512, 424, &K) && !t.matches(512, 423, &K));
    }

    #[test]
    fn deprojects_and_skips_missing_pixels() {
        let t = RayTable::new(
            2,
            1,
            &Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 1.0,
                cy: 0.5,
            },
        );
        let mut out = Vec::new();
        t.deproject_u16_mm(&[0, 0, 0xd0, 0x07], &mut out);
        assert_eq!(out, vec![[1.0, 0.0, 2.0]]);
        out.clear();
        let px: Vec<u8> = [f32::NAN, 1000.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        t.deproject_f32_mm(&px, &mut out);
        assert_eq!(out, vec![[0.5, 0.0, 1.0]]);
    }
}
