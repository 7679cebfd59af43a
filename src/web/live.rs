//! The latest-value snapshot of one teleoperation session, written by the session's command
//! path and read by viewers: a sequence lock over a fixed block of atomic words.
//!
//! The writer (one session task) never waits, locks or allocates: it bumps the sequence to odd,
//! stores the words and bumps it to even. A reader copies the words and keeps the copy only if
//! the sequence was even and unchanged around it, retrying a bounded number of times; a reader
//! that keeps losing the race gets nothing this time and asks again at its next poll. The words
//! are atomics, so a torn read is a discarded copy, never undefined behaviour.

use std::sync::atomic::{AtomicU64, Ordering, fence};

use crate::kinematics::{arm_points, forward_kinematics};
use crate::math::{PI, Real};
use crate::redundancy::{Binding, FixedPoint, Outcome, Solution};
use crate::robot::ArmModel;
use crate::world::Link;

/// What a session's last reply said, beyond the resolver's own outcomes: a malformed command or
/// a deleted world are answers too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveOutcome {
    /// A resolver outcome.
    Resolved(crate::redundancy::Outcome),
    /// The command was malformed; the session state is unchanged.
    InvalidCommand,
    /// The session's world was deleted; nothing was resolved.
    WorldDeleted,
}

/// Every resolver outcome in a fixed order (their codes in the snapshot).
const RESOLVED: [crate::redundancy::Outcome; 9] = {
    use crate::redundancy::Outcome as O;
    [
        O::Ok,
        O::Tracking,
        O::Unreachable,
        O::WristUnsafe,
        O::NoSafeElbow,
        O::JointLimits,
        O::RateLimited,
        O::VelocityLimited,
        O::SolverFailed,
    ]
};

impl LiveOutcome {
    /// The lower-case name, as in CSV output (`ok`, `tracking`, …, `invalid_command`,
    /// `world_deleted`).
    pub fn name(self) -> &'static str {
        match self {
            LiveOutcome::Resolved(o) => o.name(),
            LiveOutcome::InvalidCommand => "invalid_command",
            LiveOutcome::WorldDeleted => "world_deleted",
        }
    }

    fn code(self) -> u64 {
        match self {
            LiveOutcome::Resolved(o) => RESOLVED.iter().position(|r| *r == o).unwrap_or(0) as u64,
            LiveOutcome::InvalidCommand => RESOLVED.len() as u64,
            LiveOutcome::WorldDeleted => RESOLVED.len() as u64 + 1,
        }
    }

    fn from_code(c: u64) -> Option<Self> {
        let n = RESOLVED.len() as u64;
        match c {
            c if c < n => Some(LiveOutcome::Resolved(RESOLVED[c as usize])),
            c if c == n => Some(LiveOutcome::InvalidCommand),
            c if c == n + 1 => Some(LiveOutcome::WorldDeleted),
            _ => None,
        }
    }
}

/// The smallest link–obstacle clearance of the configuration shown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveClearance {
    /// Signed clearance, metres.
    pub value: Real,
    /// The link.
    pub link: Link,
    /// Index of the obstacle in the world's scene (of [`Frame::world_version`]).
    pub obstacle: usize,
}

/// One session's state after its last reply. `Copy` and fixed-size, so the command path
/// builds it on the stack.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Replies sent so far (commands answered, malformed ones included).
    pub replies: u64,
    /// The `seq` of the command last answered.
    pub seq: u64,
    /// When the last command was taken up, seconds since the viewer registry started.
    pub time: Real,
    /// The last reply's outcome.
    pub outcome: LiveOutcome,
    /// The configuration the robot holds or moves to (the reply's `q`), the robot's joint
    /// convention, radians; `None` before the first safe configuration.
    pub q: Option<[Real; 7]>,
    /// Its elbow angle α_E, radians.
    pub alpha: Option<Real>,
    /// Its IK branch (GC, 0–7).
    pub branch: Option<u8>,
    /// Shoulder S, elbow E, wrist W and tool point T of `q`, **world** frame, metres: the
    /// link capsules are S–E, E–W and W–T.
    pub points: Option<[[Real; 3]; 4]>,
    /// The safe band of α_E: the arc of elbow angles clear of the planes and inside the joint
    /// limits that holds `alpha`, unwrapped around it (`lo ≤ alpha ≤ hi`, radians; `alpha ± π`
    /// when every angle is); obstacles are checked by exact clearance and are not in it.
    /// `None` without `alpha` and for a hold.
    pub band: Option<(Real, Real)>,
    /// The smallest clearance, `None` without obstacles or configuration.
    pub min_clearance: Option<LiveClearance>,
    /// What kept the step from its target (`None` when `ok`).
    pub binding: Option<Binding>,
    /// The world version the step saw.
    pub world_version: u64,
    /// Distance from the pose reached to the target, metres (NaN without configuration).
    pub position_error: Real,
    /// Rotation angle from the pose reached to the target, radians (NaN without configuration).
    pub orientation_error: Real,
}

impl Default for Frame {
    fn default() -> Self {
        Frame {
            replies: 0,
            seq: 0,
            time: 0.0,
            outcome: LiveOutcome::InvalidCommand,
            q: None,
            alpha: None,
            branch: None,
            points: None,
            band: None,
            min_clearance: None,
            binding: None,
            world_version: 0,
            position_error: Real::NAN,
            orientation_error: Real::NAN,
        }
    }
}

impl Frame {
    /// The frame of a resolved step: `solution` answered command `seq` as reply number
    /// `replies`, taken up at `time` (seconds). Fixed-size work: FK of the configuration for
    /// its points, no allocation.
    pub fn resolved(
        model: &ArmModel,
        solution: &Solution,
        seq: u64,
        replies: u64,
        time: Real,
    ) -> Frame {
        let points = solution.q.map(|q| {
            let p = arm_points(model, &q);
            let tool = if model.has_tool() {
                (forward_kinematics(model, &q) * model.flange_from_tool())
                    .translation
                    .vector
            } else {
                p.flange
            };
            let wb = model.world_from_base();
            let w = |v: &crate::math::Vec3| {
                let x = wb.rotation * v + wb.translation.vector;
                [x.x, x.y, x.z]
            };
            [w(&p.shoulder), w(&p.elbow), w(&p.wrist), w(&tool)]
        });
        let d = &solution.diagnostics;
        // The safe arc (planes ∩ joint limits) holding α, unwrapped around it; the α-rate
        // window is left out, which at 1 kHz would leave a sliver.
        // A hold's arcs are those of the pose it refused, not of the configuration it holds.
        let moved = matches!(solution.outcome, Outcome::Ok | Outcome::Tracking);
        let band = match solution.alpha.filter(|_| moved) {
            Some(a) if d.safe_arcs.is_full() => Some((a - PI, a + PI)),
            Some(a) => d.safe_arcs.arc_containing(a).map(|(lo, hi)| {
                (
                    a - (a - lo).rem_euclid(2.0 * PI),
                    a + (hi - a).rem_euclid(2.0 * PI),
                )
            }),
            None => None,
        };
        Frame {
            replies,
            seq,
            time,
            outcome: LiveOutcome::Resolved(solution.outcome),
            q: solution.q.map(|q| model.joint_map().from_dh(&q).into()),
            alpha: solution.alpha,
            branch: solution.branch.map(|b| b.index()),
            points,
            band,
            min_clearance: d.min_clearance.map(|c| LiveClearance {
                value: c.value,
                link: c.link,
                obstacle: c.obstacle,
            }),
            binding: solution.binding,
            world_version: d.world_version,
            position_error: solution.position_error,
            orientation_error: solution.orientation_error,
        }
    }

    /// This frame after an answer that resolved nothing (`outcome`, on world `world_version`):
    /// the configuration shown stays the last one.
    pub fn unresolved(
        &self,
        outcome: LiveOutcome,
        seq: u64,
        replies: u64,
        time: Real,
        world_version: u64,
    ) -> Frame {
        Frame {
            replies,
            seq,
            time,
            outcome,
            world_version,
            binding: None,
            ..*self
        }
    }
}

/// Words of an encoded [`Frame`].
const WORDS: usize = 47;

/// "None" in an index word.
const NONE: u64 = u64::MAX;

/// Flag bits of word 4.
const HAS_Q: u64 = 1;
const HAS_POINTS: u64 = 2;
const HAS_BAND: u64 = 4;
const HAS_CLEARANCE: u64 = 8;
const HAS_ALPHA: u64 = 16;

fn binding_words(b: Option<Binding>) -> [u64; 3] {
    let opt = |j: Option<usize>| j.map_or(NONE, |j| j as u64);
    match b {
        None => [0, NONE, NONE],
        Some(Binding::Reach) => [1, NONE, NONE],
        Some(Binding::FixedPoint { point, plane }) => [
            2,
            match point {
                FixedPoint::Shoulder => 0,
                FixedPoint::Wrist => 1,
                FixedPoint::Tool => 2,
            },
            plane as u64,
        ],
        Some(Binding::Planes) => [3, NONE, NONE],
        Some(Binding::JointPosition { joint }) => [4, opt(joint), NONE],
        Some(Binding::AlphaRate) => [5, NONE, NONE],
        Some(Binding::JointSpeed { joint }) => [6, opt(joint), NONE],
        Some(Binding::Clearance { link, obstacle }) => [7, link.index() as u64, obstacle as u64],
        Some(Binding::Solver) => [8, NONE, NONE],
    }
}

fn binding_from(w: [u64; 3]) -> Option<Binding> {
    let opt = |j: u64| (j != NONE).then_some(j as usize);
    match w[0] {
        1 => Some(Binding::Reach),
        2 => Some(Binding::FixedPoint {
            point: match w[1] {
                0 => FixedPoint::Shoulder,
                1 => FixedPoint::Wrist,
                _ => FixedPoint::Tool,
            },
            plane: w[2] as usize,
        }),
        3 => Some(Binding::Planes),
        4 => Some(Binding::JointPosition { joint: opt(w[1]) }),
        5 => Some(Binding::AlphaRate),
        6 => Some(Binding::JointSpeed { joint: opt(w[1]) }),
        7 => Some(Binding::Clearance {
            link: *Link::ALL.get(w[1] as usize)?,
            obstacle: w[2] as usize,
        }),
        8 => Some(Binding::Solver),
        _ => None,
    }
}

impl Frame {
    fn encode(&self) -> [u64; WORDS] {
        let mut w = [0u64; WORDS];
        let f = |x: Real| x.to_bits();
        w[0] = self.replies;
        w[1] = self.seq;
        w[2] = f(self.time);
        w[3] = self.outcome.code();
        let mut flags = 0;
        if let Some(q) = self.q {
            flags |= HAS_Q;
            for (i, v) in q.iter().enumerate() {
                w[5 + i] = f(*v);
            }
        }
        if let Some(a) = self.alpha {
            flags |= HAS_ALPHA;
            w[12] = f(a);
        }
        w[13] = self.branch.map_or(NONE, u64::from);
        if let Some(p) = self.points {
            flags |= HAS_POINTS;
            for (i, v) in p.iter().flatten().enumerate() {
                w[14 + i] = f(*v);
            }
        }
        if let Some((lo, hi)) = self.band {
            flags |= HAS_BAND;
            w[26] = f(lo);
            w[27] = f(hi);
        }
        if let Some(c) = self.min_clearance {
            flags |= HAS_CLEARANCE;
            w[28] = f(c.value);
            w[29] = c.link.index() as u64;
            w[30] = c.obstacle as u64;
        }
        w[31..34].copy_from_slice(&binding_words(self.binding));
        w[34] = self.world_version;
        w[35] = f(self.position_error);
        w[36] = f(self.orientation_error);
        w[4] = flags;
        w
    }

    fn decode(w: &[u64; WORDS]) -> Option<Frame> {
        let f = Real::from_bits;
        let flags = w[4];
        let has = |bit| flags & bit != 0;
        Some(Frame {
            replies: w[0],
            seq: w[1],
            time: f(w[2]),
            outcome: LiveOutcome::from_code(w[3])?,
            q: has(HAS_Q).then(|| std::array::from_fn(|i| f(w[5 + i]))),
            alpha: has(HAS_ALPHA).then(|| f(w[12])),
            branch: (w[13] != NONE).then_some(w[13] as u8),
            points: has(HAS_POINTS)
                .then(|| std::array::from_fn(|p| std::array::from_fn(|k| f(w[14 + 3 * p + k])))),
            band: has(HAS_BAND).then(|| (f(w[26]), f(w[27]))),
            min_clearance: if has(HAS_CLEARANCE) {
                Some(LiveClearance {
                    value: f(w[28]),
                    link: *Link::ALL.get(w[29] as usize)?,
                    obstacle: w[30] as usize,
                })
            } else {
                None
            },
            binding: binding_from([w[31], w[32], w[33]]),
            world_version: w[34],
            position_error: f(w[35]),
            orientation_error: f(w[36]),
        })
    }
}

/// How many times a reader retries a copy torn by the writer before giving up for this poll.
const READ_TRIES: usize = 64;

/// The latest-value cell of one session: one writer, any number of readers.
#[derive(Debug)]
pub struct LiveView {
    /// Even: the words hold a whole frame; odd: the writer is in the middle of one. Zero:
    /// nothing published yet.
    seq: AtomicU64,
    words: [AtomicU64; WORDS],
}

impl Default for LiveView {
    fn default() -> Self {
        LiveView {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

impl LiveView {
    /// An empty cell.
    pub fn new() -> Self {
        Self::default()
    }

    /// Publishes `frame`. Only one thread may publish to a cell (its session's task): the
    /// sequence is bumped with plain stores. No lock, no allocation, no wait.
    pub fn publish(&self, frame: &Frame) {
        let words = frame.encode();
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // Orders the odd sequence before every word below (a reader that sees a new word
        // then sees the odd or a later sequence, and discards its copy).
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(words) {
            cell.store(w, Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The last frame published, `None` before the first one (or when the writer kept
    /// overwriting it through every retry).
    pub fn read(&self) -> Option<Frame> {
        for _ in 0..READ_TRIES {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 == 0 {
                return None;
            }
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let mut words = [0u64; WORDS];
            for (w, cell) in words.iter_mut().zip(&self.words) {
                *w = cell.load(Ordering::Relaxed);
            }
            // Orders the word loads before the second sequence load.
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return Frame::decode(&words);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn frame(k: u64) -> Frame {
        let x = k as Real;
        Frame {
            replies: k,
            seq: k + 1,
            time: x * 1e-3,
            outcome: LiveOutcome::from_code(k % 11).unwrap(),
            q: Some(std::array::from_fn(|i| x + i as Real)),
            alpha: Some(-x),
            branch: Some((k % 8) as u8),
            points: Some(std::array::from_fn(|p| {
                std::array::from_fn(|c| x * 10.0 + (3 * p + c) as Real)
            })),
            band: Some((-x - 1.0, -x + 1.0)),
            min_clearance: Some(LiveClearance {
                value: x * 0.5,
                link: Link::ALL[(k % 3) as usize],
                obstacle: k as usize,
            }),
            binding: Some(Binding::Clearance {
                link: Link::ALL[(k % 3) as usize],
                obstacle: (k + 2) as usize,
            }),
            world_version: k * 3,
            position_error: x * 1e-6,
            orientation_error: x * 1e-7,
        }
    }

    #[test]
    fn every_field_round_trips() {
        let mut frames = vec![Frame::default()];
        frames.extend((0..40).map(frame));
        let mut holds = frame(5);
        holds.q = None;
        holds.alpha = None;
        holds.points = None;
        holds.band = None;
        holds.min_clearance = None;
        holds.branch = None;
        frames.push(holds);
        let bindings = [
            None,
            Some(Binding::Reach),
            Some(Binding::FixedPoint {
                point: FixedPoint::Tool,
                plane: 3,
            }),
            Some(Binding::FixedPoint {
                point: FixedPoint::Shoulder,
                plane: 0,
            }),
            Some(Binding::Planes),
            Some(Binding::JointPosition { joint: Some(6) }),
            Some(Binding::JointPosition { joint: None }),
            Some(Binding::AlphaRate),
            Some(Binding::JointSpeed { joint: Some(0) }),
            Some(Binding::JointSpeed { joint: None }),
            Some(Binding::Solver),
        ];
        for (i, b) in bindings.into_iter().enumerate() {
            let mut f = frame(i as u64);
            f.binding = b;
            frames.push(f);
        }
        for f in frames {
            let back = Frame::decode(&f.encode()).expect("decodes");
            // NaN ≠ NaN: compare the bits of the two error fields.
            assert_eq!(back.position_error.to_bits(), f.position_error.to_bits());
            assert_eq!(
                back.orientation_error.to_bits(),
                f.orientation_error.to_bits()
            );
            let strip = |mut g: Frame| {
                g.position_error = 0.0;
                g.orientation_error = 0.0;
                g
            };
            assert_eq!(strip(back), strip(f));
        }
    }

    #[test]
    fn outcome_codes_cover_every_outcome_once() {
        let names: Vec<_> = (0..11)
            .map(|c| LiveOutcome::from_code(c).unwrap().name())
            .collect();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), 11);
        assert!(LiveOutcome::from_code(11).is_none());
        assert_eq!(
            LiveOutcome::from_code(LiveOutcome::Resolved(Outcome::SolverFailed).code()),
            Some(LiveOutcome::Resolved(Outcome::SolverFailed))
        );
    }

    #[test]
    fn nothing_before_the_first_publish_then_the_latest() {
        let v = LiveView::new();
        assert!(v.read().is_none());
        v.publish(&frame(1));
        v.publish(&frame(2));
        assert_eq!(v.read(), Some(frame(2)));
    }

    /// A writer publishing as fast as it can and readers copying meanwhile: every copy a reader
    /// keeps is one whole frame (every field from the same `k`), and frames only move forward.
    #[test]
    fn readers_never_see_a_torn_frame() {
        let v = Arc::new(LiveView::new());
        // Published before the writer thread starts, so that readers always have a frame.
        v.publish(&frame(1));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let writer = {
            let (v, stop) = (v.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut k = 2;
                while !stop.load(Ordering::Relaxed) {
                    v.publish(&frame(k));
                    k += 1;
                }
                k
            })
        };
        let readers: Vec<_> = (0..2)
            .map(|_| {
                let v = v.clone();
                std::thread::spawn(move || {
                    let (mut kept, mut last) = (0, 0);
                    for _ in 0..20_000 {
                        if let Some(f) = v.read() {
                            assert_eq!(f, frame(f.replies), "a torn frame");
                            assert!(f.replies >= last, "went backwards");
                            last = f.replies;
                            kept += 1;
                        }
                    }
                    kept
                })
            })
            .collect();
        let kept: usize = readers.into_iter().map(|r| r.join().unwrap()).sum();
        stop.store(true, Ordering::Relaxed);
        let written = writer.join().unwrap();
        assert!(written > 2);
        assert!(kept > 0, "readers kept no frame at all");
    }
}
