//! Built-in arms.
//!
//! - `paper`: the arm of Wang, Jia, Xi & Buether (Table I, given there in millimetres). The paper
//!   gives no joint or speed limits, so the preset has none (±π, unlimited speed), and it keeps the
//!   paper's conventional reference direction.
//! - `iiwa7`, `iiwa14`: KUKA LBR iiwa 7 R800 and 14 R820 in the DH convention of Faria et al.
//!   (2018), α = −90, 90, 90, −90, −90, 90, 0°, with KUKA's joint and speed limits, and the
//!   stereographic reference direction pointing into the mount.
//!
//! Link radii are bounding-capsule estimates (override them in a config for your arm's outline).

use super::{ArmModel, ArmSpec, DhRow, JointMap, LinkRadii, ReferenceDirection};
use crate::math::{PI, Pose, Real};

/// Names of the built-in presets, in catalogue order.
pub const PRESET_NAMES: [&str; 3] = ["paper", "iiwa7", "iiwa14"];

const DEG: Real = PI / 180.0;

fn dh(alpha_deg: [Real; 7], d: [Real; 7]) -> [DhRow; 7] {
    std::array::from_fn(|i| DhRow {
        a: 0.0,
        alpha: alpha_deg[i] * DEG,
        d: d[i],
    })
}

fn deg7(v: [Real; 7]) -> [Real; 7] {
    v.map(|x| x * DEG)
}

/// The built-in arm called `name`, or `None`.
///
/// # Examples
/// ```
/// let iiwa = elbowroom::robot::preset("iiwa14").unwrap();
/// assert_eq!(iiwa.d_se(), 0.420);
/// ```
pub fn preset(name: &str) -> Option<ArmModel> {
    let spec = match name {
        "paper" => {
            // Table I, millimetres.
            const MM: Real = 1e-3;
            ArmSpec {
                name: "paper".into(),
                dh: dh(
                    [-90.0, 90.0, -90.0, 90.0, -90.0, 90.0, 0.0],
                    [300.0, 0.0, 328.0, 0.0, 276.5, 0.0, 380.0].map(|x| x * MM),
                ),
                lower: [-PI; 7],
                upper: [PI; 7],
                velocity: [Real::INFINITY; 7],
                // The paper models links as lines; 30 mm bounds a slim arm of this size and
                // keeps the shoulder clear of the paper's own planes (0.0495 m away).
                link_radii: LinkRadii {
                    upper_arm: 0.03,
                    forearm: 0.03,
                    hand: 0.03,
                },
                world_from_base: Pose::identity(),
                flange_from_tool: Pose::identity(),
                reference: ReferenceDirection::Conventional,
                joint_map: JointMap::default(),
            }
        }
        "iiwa7" | "iiwa14" => {
            let (d, velocity_deg) = if name == "iiwa7" {
                (
                    [0.340, 0.0, 0.400, 0.0, 0.400, 0.0, 0.126],
                    [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0],
                )
            } else {
                (
                    [0.360, 0.0, 0.420, 0.0, 0.400, 0.0, 0.126],
                    [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0],
                )
            };
            let limit = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
            ArmSpec {
                name: name.into(),
                dh: dh([-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0], d),
                lower: deg7(limit.map(|x| -x)),
                upper: deg7(limit),
                velocity: deg7(velocity_deg),
                link_radii: LinkRadii {
                    upper_arm: 0.08,
                    forearm: 0.07,
                    hand: 0.06,
                },
                world_from_base: Pose::identity(),
                flange_from_tool: Pose::identity(),
                reference: ReferenceDirection::into_mount(),
                joint_map: JointMap::default(),
            }
        }
        _ => return None,
    };
    Some(ArmModel::new(spec).expect("built-in presets are valid SRS arms (tested)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_builds() {
        for name in PRESET_NAMES {
            assert_eq!(preset(name).unwrap().name(), name);
        }
        assert!(preset("nope").is_none());
    }
}
