//! Ghost rule (c): a depth camera that covers a ghost's region sees it free.
//!
//! The point cloud cannot tell free space from occluded space (it is foreground only, the
//! robot removed), so the evidence is the frame's coarse range image
//! (`perception::range_image`): per cell the nearest return of every pixel, background and
//! robot included, floor returns excepted, and unknown where any pixel returned nothing. Only a
//! camera whose config opts in (`[cameras.depth] clears_ghosts`, [`CameraRequirement`]) sends
//! one, and the core uses it only from an accepted frame that is fresh.
//!
//! A ghost is seen free by a frame captured at `t` (not before the ghost was last seen) when
//! every ball of its region is. The region is, per part, the bounding ball of the part's
//! capsule grown by the ghost's reach at `t` and by [`FREE_SPACE_MARGIN_M`]: it holds every
//! inflated capsule the laws count for the ghost. A ball is seen free when all of:
//! - it is wholly in front of the camera (nearest depth at least [`MIN_DEPTH_M`]);
//! - its projection (the exact tangent bounds in x and y) lies wholly inside the image;
//! - every cell the projection's bounding box touches is known and its nearest return is
//!   deeper than the ball's far side (the centre's depth along the optical axis + the radius).
//!
//! Every ray through the ball then returned from beyond it, or from the floor: nothing above
//! the floor clip is in it. Any doubt keeps the ghost: an invalid pose or image, a NaN, an
//! unknown cell, a ball that reaches behind the camera or out of the image.
//!
//! Limits: the reach grows at the human speed from the loss (1.6 m/s), so the region soon
//! outgrows the view or the range of the camera; depth clears a ghost only soon after the loss
//! or where the view is wide and clear to beyond the region. A real person obeying the speed
//! bound is always inside the region, so what the rule drops is a ghost nobody stands in: a
//! tracker's phantom, or a person who is invisible to the depth camera (lower than the floor
//! clip, or thinner than the pixel spacing). Cells are coarse: a return anywhere in a touched
//! cell blocks, so a person standing next to the region keeps it.

use crate::perception::range_image::RangeImage;

#[cfg(doc)]
use super::config::CameraRequirement;
use super::config::Persistence;
use super::ghosts::{Ghost, Ghosts};
use super::time::Time;

/// Added to every ball's radius (m): the depth camera's pose and depth error and the
/// skeleton camera's position error, so a miscalibration of up to this much cannot make an
/// occupied region look free.
pub const FREE_SPACE_MARGIN_M: f64 = 0.10;

/// A ball must stay at least this far in front of the camera (m) (depth cameras return
/// nothing closer than ~0.3 m anyway; this keeps the projection well defined).
pub const MIN_DEPTH_M: f64 = 0.05;

/// A range image whose pose is a rotation and whose numbers are usable.
fn is_valid(image: &RangeImage) -> bool {
    let r = &image.rotation;
    let finite = r.iter().flatten().all(|v| v.is_finite())
        && image.translation.iter().all(|v| v.is_finite())
        && [image.fx, image.fy, image.cx, image.cy]
            .iter()
            .all(|v| v.is_finite());
    if !finite || image.fx <= 0.0 || image.fy <= 0.0 {
        return false;
    }
    // R R^T = I and det R = +1, to 1e-6.
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-6 {
                return false;
            }
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    (det - 1.0).abs() <= 1e-6 && image.nearest_mm.len() == image.cols as usize * image.rows as usize
}

/// The range of `t = x / z` over a ball (centre `x`, `z` in one image axis, radius `r`,
/// `d = z² − r² > 0`): the two tangent planes through the optical centre.
fn tangents(x: f64, z: f64, r: f64, d: f64) -> (f64, f64) {
    let s = r * (x * x + d).sqrt();
    ((x * z - s) / d, (x * z + s) / d)
}

/// The cells `lo..=hi` a projected interval `[t0, t1]` touches, when wholly inside `0..n`.
fn cells(t0: f64, t1: f64, f: f64, c: f64, n: u32) -> Option<(u32, u32)> {
    let (a, b) = (f * t0 + c, f * t1 + c);
    // NaN fails both comparisons.
    (a >= 0.0 && b < f64::from(n)).then(|| (a.floor() as u32, b.floor() as u32))
}

/// Whether `image` sees the ball at world `centre` with `radius` free (module docs).
pub fn sees_ball_free(image: &RangeImage, centre: [f64; 3], radius: f64) -> bool {
    if !is_valid(image) || !radius.is_finite() || radius < 0.0 {
        return false;
    }
    let [x, y, z] = image.to_camera(centre);
    let near = z - radius;
    if near.is_nan() || near < MIN_DEPTH_M {
        return false;
    }
    let d = z * z - radius * radius;
    let (tx0, tx1) = tangents(x, z, radius, d);
    let (ty0, ty1) = tangents(y, z, radius, d);
    let (Some((c0, c1)), Some((r0, r1))) = (
        cells(tx0, tx1, image.fx, image.cx, image.cols),
        cells(ty0, ty1, image.fy, image.cy, image.rows),
    ) else {
        return false;
    };
    let far_mm = (z + radius) * 1e3;
    (r0..=r1)
        .all(|row| (c0..=c1).all(|col| image.at(col, row).is_some_and(|n| f64::from(n) > far_mm)))
}

/// The balls of a ghost's region at `t`: per part, its capsule's bounding ball grown by the
/// reach and [`FREE_SPACE_MARGIN_M`].
pub fn region(ghost: &Ghost, t: Time, human_speed_mps: f64) -> Vec<([f64; 3], f64)> {
    let grow = ghost.reach_m(t, human_speed_mps) + FREE_SPACE_MARGIN_M;
    ghost
        .capsules
        .parts
        .iter()
        .map(|p| {
            let c = std::array::from_fn(|k| 0.5 * (p.a[k] + p.b[k]));
            let half = 0.5
                * ((p.b[0] - p.a[0]).powi(2)
                    + (p.b[1] - p.a[1]).powi(2)
                    + (p.b[2] - p.a[2]).powi(2))
                .sqrt();
            (c, half + p.radius + grow)
        })
        .collect()
}

/// Whether a range image captured at `t` sees the whole region of `ghost` free. A frame
/// captured before the ghost was last seen says nothing; a ghost without parts is never free.
pub fn ghost_seen_free(ghost: &Ghost, image: &RangeImage, t: Time, human_speed_mps: f64) -> bool {
    if t < ghost.last_seen {
        return false;
    }
    let balls = region(ghost, t, human_speed_mps);
    !balls.is_empty() && balls.iter().all(|(c, r)| sees_ball_free(image, *c, *r))
}

/// An accepted fresh depth frame of a camera that may clear ghosts, captured at `t`: every
/// ghost whose region it sees free goes (counted as `seen_free`).
pub fn on_free_space(ghosts: &mut Ghosts, image: &RangeImage, t: Time, cfg: &Persistence) {
    ghosts.drop_seen_free(|g| ghost_seen_free(g, image, t, cfg.human_speed_mps));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::tests::standing;
    use crate::geometry::{BodyCapsules, HumanModel, body_capsules};
    use crate::perception::extrinsics::Extrinsics;
    use crate::perception::range_image::{ONLY_FLOOR, UNKNOWN};
    use crate::protocol::sensor::Intrinsics;

    /// A Kinect v2 depth image (512 × 424) in 16-pixel cells.
    const K: Intrinsics = Intrinsics {
        fx: 365.46 / 16.0,
        fy: 365.46 / 16.0,
        cx: 254.88 / 16.0,
        cy: 205.40 / 16.0,
    };

    /// A camera at `at` looking along world -x, 1.2 m up (camera x = world +y, y = down).
    fn pose_at(x: f64) -> Extrinsics {
        Extrinsics::from_euler_xyz_deg([x, 0.0, 1.2], 0.0, -90.0, 90.0)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn image(value: u16) -> RangeImage {
        RangeImage::filled(&pose_at(4.0), &K, 32, 26, value)
    }

    fn caps(id: u64, x: f64, y: f64) -> BodyCapsules {
        body_capsules(
            &HumanModel::example(),
            crate::core::JointSet::KinectV2_25,
            &standing(id, x, y, false),
        )
    }

    fn cfg() -> Persistence {
        Persistence {
            human_speed_mps: 1.6,
            exit_areas: Vec::new(),
        }
    }

    /// A ghost of a person at (1, 0) last seen at 1.9 s.
    fn ghosts() -> Ghosts {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        g.on_frame("cam0", t(1900), &[caps(1, 1.0, 0.0)], &cfg());
        g.on_frame("cam0", t(2000), &[], &cfg());
        assert_eq!(g.list().len(), 1);
        g
    }

    #[test]
    fn the_pose_looks_along_minus_x() {
        let p = pose_at(4.0);
        let w = p.to_world([0.0, 0.0, 3.0]);
        assert!((w[0] - 1.0).abs() < 1e-9 && w[1].abs() < 1e-9 && (w[2] - 1.2).abs() < 1e-9);
        let w = p.to_world([0.0, 1.0, 3.0]);
        assert!((w[2] - 0.2).abs() < 1e-9, "camera y is down: {w:?}");
    }

    #[test]
    fn a_ghost_seen_free_soon_after_the_loss_goes() {
        let mut g = ghosts();
        // The wall behind it at 4.5 m: every ray passes the region (far side ~3.8 m).
        on_free_space(&mut g, &image(4500), Time::from_millis(2000), &cfg());
        assert!(g.list().is_empty());
        assert_eq!(g.counts.seen_free, 1);
    }

    #[test]
    fn floor_cells_do_not_block_but_unknown_cells_do() {
        let t = Time::from_millis(2000);
        let mut floor = image(4500);
        for col in 0..32 {
            for row in 13..26 {
                floor.nearest_mm[row * 32 + col] = ONLY_FLOOR;
            }
        }
        let mut g = ghosts();
        on_free_space(&mut g, &floor, t, &cfg());
        assert!(g.list().is_empty(), "floor returns are no obstacle");
        // One unknown cell where the region projects (the image centre).
        let mut dark = image(4500);
        dark.nearest_mm[13 * 32 + 16] = UNKNOWN;
        let mut g = ghosts();
        on_free_space(&mut g, &dark, t, &cfg());
        assert_eq!(g.list().len(), 1, "no return is no evidence");
    }

    #[test]
    fn an_occluder_in_front_or_a_late_frame_keeps_the_ghost() {
        let t = Time::from_millis;
        // The arm between the camera and the region.
        let mut arm = image(4500);
        arm.add_return([2.5, 0.0, 1.0]);
        let mut g = ghosts();
        on_free_space(&mut g, &arm, t(2000), &cfg());
        assert_eq!(g.list().len(), 1);
        // A clear view 0.6 s later: the reach (1.1 m) carries the region beyond the wall and
        // out of the image.
        on_free_space(&mut g, &image(4500), t(2600), &cfg());
        assert_eq!(g.list().len(), 1);
        // A frame captured before the ghost was last seen says nothing.
        on_free_space(&mut g, &image(4500), t(1800), &cfg());
        assert_eq!(g.list().len(), 1);
    }

    #[test]
    fn a_ball_behind_or_beside_the_camera_or_a_bad_pose_is_not_free() {
        let img = image(9000);
        // Centre of view, 3 m away: free.
        assert!(sees_ball_free(&img, [1.0, 0.0, 1.2], 0.3));
        // Reaching behind the camera.
        assert!(!sees_ball_free(&img, [3.8, 0.0, 1.2], 0.3));
        assert!(!sees_ball_free(&img, [5.0, 0.0, 1.2], 0.3));
        // Partly outside the image (35 deg to the side).
        assert!(!sees_ball_free(&img, [1.0, 2.1, 1.2], 0.3));
        // Just in front of the returns (far side 8.3 m), and beyond them (9.3 m).
        assert!(sees_ball_free(&img, [-4.0, 0.0, 1.2], 0.3));
        assert!(!sees_ball_free(&img, [-5.0, 0.0, 1.2], 0.3));
        assert!(!sees_ball_free(&img, [1.0, 0.0, 1.2], f64::NAN));
        let mut bad = img.clone();
        bad.rotation[0][0] = 2.0;
        assert!(!sees_ball_free(&bad, [1.0, 0.0, 1.2], 0.3));
        let mut short = img;
        short.nearest_mm.pop();
        assert!(!sees_ball_free(&short, [1.0, 0.0, 1.2], 0.3));
    }

    /// Points along every part's axis of a body (inside its capsules).
    fn body_points(b: &BodyCapsules) -> Vec<[f64; 3]> {
        b.parts
            .iter()
            .flat_map(|p| {
                (0..=8).map(move |k| {
                    let s = f64::from(k) / 8.0;
                    std::array::from_fn(|i| p.a[i] + s * (p.b[i] - p.a[i]))
                })
            })
            .collect()
    }

    proptest::proptest! {
        #[test]
        fn a_region_holding_a_return_is_never_seen_free(
            x in 2.0f64..8.0,
            cam_y in -1.5f64..1.5,
            body in (-1.0f64..1.5, -1.5f64..1.5),
            wall in 1u16..u16::MAX,
            dt_ms in 0u64..400,
            k in 0usize..1000,
        ) {
            // The body the tracker lost is still there: some of its points are returns (a
            // depth camera sees part of a person, or the arm occludes part of them).
            let pose = Extrinsics::from_euler_xyz_deg([x, cam_y, 1.2], 0.0, -90.0, 90.0)
                .unwrap_or_else(|e| panic!("{e}"));
            let mut img = RangeImage::filled(&pose, &K, 32, 26, wall);
            let person = caps(1, body.0, body.1);
            let points = body_points(&person);
            for p in points.iter().skip(k % points.len()).step_by(7) {
                img.add_return(*p);
            }
            let mut g = Ghosts::default();
            g.on_frame("cam0", Time::from_millis(1000), &[person], &cfg());
            g.on_frame("cam0", Time::from_millis(1100), &[], &cfg());
            let ghost = &g.list()[0];
            let t = Time::from_millis(1100 + dt_ms);
            // Unless every return fell outside the image or below the floor clip.
            let seen = points.iter().skip(k % points.len()).step_by(7).any(|p| {
                p[2] >= crate::perception::range_image::MAX_FLOOR_CLIP_M
                    && img.cell_of(img.to_camera(*p)).is_some()
            });
            if seen {
                proptest::prop_assert!(!ghost_seen_free(ghost, &img, t, 1.6));
            }
        }

        #[test]
        fn a_ball_inside_the_view_with_every_ray_beyond_it_is_seen_free(
            dist in 0.8f64..6.0,
            az in -0.4f64..0.4,
            el in -0.4f64..0.4,
            frac in 0.0f64..1.0,
            beyond_mm in 1.0f64..3000.0,
        ) {
            // A ball whose every point is within 28 deg of the optical axis is inside the
            // image (its half-angles are 34.9 deg wide and 29.3 deg tall).
            let theta = (az * az + el * el).sqrt();
            let max_alpha = 28f64.to_radians() - theta;
            proptest::prop_assume!(max_alpha > 0.01);
            let r = dist * (max_alpha * frac).sin();
            let dir = [az.sin() * el.cos(), el.sin(), az.cos() * el.cos()];
            let c_cam = dir.map(|v| v * dist);
            proptest::prop_assume!(c_cam[2] - r >= MIN_DEPTH_M + 1e-6);
            let far_mm = (c_cam[2] + r) * 1e3 + beyond_mm;
            proptest::prop_assume!(far_mm < f64::from(u16::MAX) - 1.0);
            let pose = pose_at(4.0);
            let img = RangeImage::filled(&pose, &K, 32, 26, far_mm.ceil() as u16);
            let centre = pose.to_world(c_cam);
            proptest::prop_assert!(sees_ball_free(&img, centre, r));
            // And one return inside it makes it not free.
            let mut blocked = img.clone();
            let inside = pose.to_world(dir.map(|v| v * (dist - 0.5 * r)));
            blocked.add_return(inside);
            if inside[2] >= crate::perception::range_image::MAX_FLOOR_CLIP_M {
                proptest::prop_assert!(!sees_ball_free(&blocked, centre, r));
            }
        }
    }
}
