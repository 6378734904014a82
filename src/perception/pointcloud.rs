//! The point-cloud pipeline: world transform, crop, background removal, robot self-filter,
//! outlier guard and separation.
