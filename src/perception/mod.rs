//! Perception (pure): joint sets, depth deprojection, background and robot self-filtering, point-cloud separation.
