//! The scene of obstacles (parry3d-f64) and the signed clearance of the arm's link capsules.
