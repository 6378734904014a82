//! Depth deprojection: a per-pixel ray table from pinhole intrinsics, and depth images to
//! camera-frame points.
