//! The scene of obstacles (parry3d-f64) and the signed clearance of the arm's link capsules.
//!
//! - [`scene`]: obstacle shapes with poses, validated once; parry shapes and world AABBs built
//!   on insertion; a version counter bumped by every change.
//! - [`clearance`](mod@clearance): the links as world-frame capsules (S–E, E–W, W–tool), the signed clearance
//!   of each link–obstacle pair (negative when penetrating) within an influence distance, and
//!   its derivative in the elbow angle α for the resolver's linearisation.
//! - [`mesh`] and [`cloud`]: triangle meshes (open surfaces or closed solids) and point clouds
//!   in box trees, whose clearance costs logarithmically in their size.

mod bvh;
pub mod clearance;
pub mod cloud;
pub mod mesh;
pub mod scene;

pub use clearance::{
    ClearanceReport, ClearanceSummary, HINTED_OBSTACLES, Link, LinkCapsule, LinkCapsules,
    NearestHints, PairClearance, PairSlope, SlopeReport, clearance, clearance_and_slope,
    clearance_and_slope_into, clearance_into, hinted_clearance_and_slope_into,
    hinted_clearance_into, links_clearance_into, min_clearance,
};
pub use scene::{Obstacle, ObstacleShape, Scene, SceneError, WorldAabb};
pub mod environment;
pub mod file;
pub mod spec;

pub use environment::{World, min_plane_distance, plane_in_base};
pub use file::{
    WorldFile, WorldFileError, load_world, load_world_file, parse_world, parse_world_file,
};
pub use spec::{DEFAULT_SAFE_POINT, EditError, PlaneSpec, WorldEdit};
