//! Collision world of the UR5 in rapier3d: one capsule per DH link, a box for the camera on the
//! flange, optionally a box for an object the gripper holds, and the table as a large box under
//! the base, all in the UR5 base frame.
//!
//! Each link `i = 1..6` is a kinematic body at the DH frame `0Ti` carrying a capsule from the
//! origin of frame `i−1` to the origin of frame `i` (that segment is fixed in frame `i`). The
//! DH segments put the upper arm and forearm in one plane through the base axis (the real arm's
//! lateral shoulder/elbow offsets are folded into `d4`), so a folded elbow shows up as the wrist or
//! forearm meeting the upper arm or the shoulder column. The table is a fixed body.
//!
//! Pairs that never report: adjacent links; the camera and link 6 (one body); link 1 and the table
//! (the shoulder column stands on the base, which sits on the table); and the two pairs of wrist
//! links whose DH segments stay a constant distance apart for every `q` — links 3–5 (`d4`) and
//! links 4–6 (`d5`) — so with realistic radii they would either never touch or always do; the
//! held object and link 6 or the camera (the gripper holds it) and the held object and the table
//! (it rests there at both ends of a task: putting it down is the task, not a collision).
//!
//! Every collider enables all active collision types: rapier's default skips kinematic–fixed and
//! kinematic–kinematic pairs, which are the only pairs here.
//!
//! Before rapier, a cheap proof of clearance: each part inside a sphere-swept segment (a link's
//! own capsule; a box's along its longest axis), exact segment distances in f64 between the
//! tested pairs and heights above the table top. When every bound clears the margin by
//! [`BOUND_SLACK`], no pair can be reported and rapier is skipped; otherwise it decides, as
//! before. The servo loop's arm is far from every contact on almost every step.

use crate::ur5::{joint_frames, link_transform};
use fusionservo_core::se3::{check_rigid, rotation, translation};
use fusionservo_core::{Mat4, Vec3};
use nalgebra::{Rotation3, UnitQuaternion};
use rapier3d::prelude::*;

/// Number of collision parts: the table, links 1–6, the camera, the held object.
const PARTS: usize = 9;
/// Part index of the table (lowest, so that table contacts are reported first).
const TABLE: usize = 0;
/// Part index of the camera.
const CAMERA: usize = 7;
/// Part index of the held object (absent unless [`CollisionConfig::held`] is set).
const HELD: usize = 8;
/// Names of the parts, by index: the table, links 1–6 (UR link names), the camera, the held object.
const PART_NAMES: [&str; PARTS] = [
    "the table",
    "link 1 (shoulder)",
    "link 2 (upper arm)",
    "link 3 (forearm)",
    "link 4 (wrist 1)",
    "link 5 (wrist 2)",
    "link 6 (wrist 3)",
    "the camera",
    "the held object",
];
/// Pairs of parts that are never tested (see the module docs).
const SKIPPED_PAIRS: [(usize, usize); 12] =
    [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, CAMERA), (TABLE, 1), (3, 5), (4, 6), (6, HELD), (CAMERA, HELD), (TABLE, HELD)];
/// Half-extent of the table box in x and y (m): far beyond the UR5's 0.85 m reach.
const TABLE_HALF_SIDE: f64 = 5.0;
/// Half-thickness of the table box (m).
const TABLE_HALF_THICKNESS: f64 = 0.5;
/// Clearance beyond the margin (m) the bounds must show before rapier is skipped: far above the
/// rounding of rapier's f32 shapes at the arm's scale (≈ 1e-7 m).
const BOUND_SLACK: f64 = 1e-4;

/// Geometry of the collision world, in metres, in the UR5 base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionConfig {
    /// Capsule radii of links 1–6. Default `[0.06, 0.06, 0.05, 0.045, 0.045, 0.045]`: shoulder and
    /// upper arm Ø 0.12 (joint housings), forearm Ø 0.10, wrists Ø 0.09 — the UR5's housings,
    /// rounded up.
    pub link_radii: [f64; 6],
    /// z of the table top in the base frame. Default 0: the base stands on the table.
    pub table_height: f64,
    /// Half-extents of the camera box (camera frame x, y, z). The box lies on the optical axis
    /// behind the camera origin, `z ∈ [−2·hz, 0]`. Default `(0.045, 0.02, 0.025)`: a
    /// ZED-Mini-sized body that fills the 0.05 m between the flange and the default camera.
    pub camera_half_extents: Vec3,
    /// Safety margin (m): parts closer than this count as colliding. Default 0.01.
    pub margin: f64,
    /// A box the gripper holds, rigidly on the flange. Default none.
    pub held: Option<HeldBox>,
}

/// A held object's collision box: its centre and axes in the flange frame, and its half-extents (m).
#[derive(Debug, Clone, PartialEq)]
pub struct HeldBox {
    /// `flangeTbox`: the box's centre and axes in the flange frame.
    pub pose: Mat4,
    /// Half-extents along the box's axes.
    pub half_extents: Vec3,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            link_radii: [0.06, 0.06, 0.05, 0.045, 0.045, 0.045],
            table_height: 0.0,
            camera_half_extents: Vec3::new(0.045, 0.02, 0.025),
            margin: 0.01,
            held: None,
        }
    }
}

impl CollisionConfig {
    /// Checks that every length is finite and positive (the margin and table height may be 0 or,
    /// for the table, negative).
    pub fn validate(&self) -> Result<(), String> {
        if let Some(r) = self.link_radii.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
            return Err(format!("collision link radii must be finite and > 0, got {r}"));
        }
        if !self.table_height.is_finite() {
            return Err(format!("collision table height must be finite, got {}", self.table_height));
        }
        if !self.camera_half_extents.iter().all(|h| h.is_finite() && *h > 0.0) {
            return Err(format!(
                "camera box half-extents must be finite and > 0, got {:?}",
                self.camera_half_extents.as_slice()
            ));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(format!("collision margin must be finite and ≥ 0, got {}", self.margin));
        }
        if let Some(held) = &self.held {
            check_rigid(&held.pose).map_err(|e| format!("held box pose: {e}"))?;
            if !held.half_extents.iter().all(|h| h.is_finite() && *h > 0.0) {
                return Err(format!("held box half-extents must be finite and > 0, got {:?}", held.half_extents.as_slice()));
            }
        }
        Ok(())
    }
}

/// rapier pose (f32) of a rigid 4×4 transform.
fn to_pose(t: &Mat4) -> Pose {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation(t)));
    let p = translation(t);
    Pose::from_parts(
        Vector::new(p.x as Real, p.y as Real, p.z as Real),
        Rotation::from_xyzw(q.i as Real, q.j as Real, q.k as Real, q.w as Real).normalize(),
    )
}

/// rapier vector (f32) of a 3-vector.
fn to_vector(v: &Vec3) -> Vector {
    Vector::new(v.x as Real, v.y as Real, v.z as Real)
}

/// Collision groups of a part: its own bit, and a filter without the parts it skips.
fn groups(part: usize) -> InteractionGroups {
    let skipped = SKIPPED_PAIRS
        .iter()
        .filter_map(|&(a, b)| if a == part { Some(b) } else if b == part { Some(a) } else { None })
        .fold(0u32, |bits, other| bits | 1 << other);
    InteractionGroups::new(
        Group::from_bits_truncate(1 << part),
        Group::from_bits_truncate(!skipped),
        InteractionTestMode::And,
    )
}

/// A part inside a sphere-swept segment `a–b` of `radius`, fixed in link frame `frame`.
#[derive(Debug, Clone, Copy)]
struct Bound {
    part: usize,
    frame: usize,
    a: Vec3,
    b: Vec3,
    radius: f64,
}

impl Bound {
    /// The sphere-swept segment along the longest axis of a box (centre and axes `pose`), which
    /// contains it: a box point is at most the other two half-extents' norm from that axis.
    fn of_box(part: usize, pose: &Mat4, half: &Vec3) -> Self {
        let k = half.imax();
        let axis = rotation(pose).column(k).into_owned() * half[k];
        let c = translation(pose);
        let radius = (0..3).filter(|&j| j != k).map(|j| half[j] * half[j]).sum::<f64>().sqrt();
        Bound { part, frame: 6, a: c - axis, b: c + axis, radius }
    }
}

/// Distance between the segments `p1–q1` and `p2–q2` (Ericson, *Real-Time Collision Detection*,
/// §5.1.9: the closest points' parameters, clamped to the segments).
fn segment_distance(p1: &Vec3, q1: &Vec3, p2: &Vec3, q2: &Vec3) -> f64 {
    let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let tiny = 1e-18;
    let (s, t) = if a <= tiny && e <= tiny {
        (0.0, 0.0)
    } else if a <= tiny {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= tiny {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let s = if denom > 0.0 { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let t = (b * s + f) / e;
            if t < 0.0 {
                ((-c / a).clamp(0.0, 1.0), 0.0)
            } else if t > 1.0 {
                (((b - c) / a).clamp(0.0, 1.0), 1.0)
            } else {
                (s, t)
            }
        }
    };
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

/// The UR5, its camera and the table in a rapier world, posed by joint positions.
pub struct CollisionWorld {
    margin: f64,
    /// Every part but the table, bounded; the pairs of `bounds` tested, and the bounds tested
    /// against the table top at `table_top`.
    bounds: Vec<Bound>,
    pairs: Vec<(usize, usize)>,
    on_table: Vec<usize>,
    table_top: f64,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    links: [RigidBodyHandle; 6],
    pipeline: CollisionPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
}

impl std::fmt::Debug for CollisionWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionWorld").field("margin", &self.margin).finish_non_exhaustive()
    }
}

impl CollisionWorld {
    /// Builds the world of `config` with the camera box on the flange at `hand_eye`
    /// (`flangeTcamera`, rigid); see [`CollisionConfig::validate`] for what else is refused.
    pub fn new(config: &CollisionConfig, hand_eye: &Mat4) -> Result<Self, String> {
        Self::with_collision_types(config, hand_eye, ActiveCollisionTypes::all())
    }

    /// Builds the world with the given active collision types on every collider.
    fn with_collision_types(config: &CollisionConfig, hand_eye: &Mat4, types: ActiveCollisionTypes) -> Result<Self, String> {
        config.validate()?;
        check_rigid(hand_eye).map_err(|e| format!("hand-eye transform of the camera box: {e}"))?;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let collider = |shape: SharedShape, part: usize, pose: Pose| {
            ColliderBuilder::new(shape)
                .position(pose)
                .collision_groups(groups(part))
                .active_collision_types(types)
                .user_data(part as u128)
                .build()
        };

        let table = bodies.insert(RigidBodyBuilder::fixed());
        let top = Vec3::new(0.0, 0.0, config.table_height - TABLE_HALF_THICKNESS);
        let slab = SharedShape::cuboid(TABLE_HALF_SIDE as Real, TABLE_HALF_SIDE as Real, TABLE_HALF_THICKNESS as Real);
        let slab = collider(slab, TABLE, Pose::from_translation(to_vector(&top)));
        colliders.insert_with_parent(slab, table, &mut bodies);

        let links: [RigidBodyHandle; 6] = std::array::from_fn(|i| {
            let body = bodies.insert(RigidBodyBuilder::kinematic_position_based());
            // Origin of frame i−1 seen from frame i; independent of q_i.
            let start = translation(&fusionservo_core::se3::inverse(&link_transform(i, 0.0)));
            let capsule = SharedShape::capsule(to_vector(&start), Vector::ZERO, config.link_radii[i] as Real);
            colliders.insert_with_parent(collider(capsule, i + 1, Pose::IDENTITY), body, &mut bodies);
            body
        });

        let h = config.camera_half_extents;
        let mut box_centre = Mat4::identity();
        box_centre[(2, 3)] = -h.z;
        let camera_box = SharedShape::cuboid(h.x as Real, h.y as Real, h.z as Real);
        colliders.insert_with_parent(
            collider(camera_box, CAMERA, to_pose(&(hand_eye * box_centre))),
            links[5],
            &mut bodies,
        );
        if let Some(held) = &config.held {
            let h = held.half_extents;
            let shape = SharedShape::cuboid(h.x as Real, h.y as Real, h.z as Real);
            colliders.insert_with_parent(collider(shape, HELD, to_pose(&held.pose)), links[5], &mut bodies);
        }

        let mut bounds: Vec<Bound> = (0..6)
            .map(|i| {
                let a = translation(&fusionservo_core::se3::inverse(&link_transform(i, 0.0)));
                Bound { part: i + 1, frame: i + 1, a, b: Vec3::zeros(), radius: config.link_radii[i] }
            })
            .collect();
        bounds.push(Bound::of_box(CAMERA, &(hand_eye * box_centre), &config.camera_half_extents));
        if let Some(held) = &config.held {
            bounds.push(Bound::of_box(HELD, &held.pose, &held.half_extents));
        }
        let tested = |a: usize, b: usize| !SKIPPED_PAIRS.contains(&(a.min(b), a.max(b)));
        let pairs = (0..bounds.len())
            .flat_map(|i| (i + 1..bounds.len()).map(move |j| (i, j)))
            .filter(|&(i, j)| tested(bounds[i].part, bounds[j].part))
            .collect();
        let on_table = (0..bounds.len()).filter(|&i| tested(TABLE, bounds[i].part)).collect();

        Ok(Self {
            margin: config.margin,
            bounds,
            pairs,
            on_table,
            table_top: config.table_height,
            bodies,
            colliders,
            links,
            pipeline: CollisionPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
        })
    }

    /// Poses the arm at the link frames `frames` ([`joint_frames`]) and runs rapier's broad and
    /// narrow phases.
    fn update(&mut self, frames: &[Mat4; 7]) {
        for (handle, frame) in self.links.iter().zip(&frames[1..]) {
            if let Some(body) = self.bodies.get_mut(*handle) {
                body.set_position(to_pose(frame), false);
            }
        }
        self.pipeline.step(
            self.margin as Real,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &(),
            &(),
        );
    }

    /// Whether the bounds prove every tested pair at least the margin (plus [`BOUND_SLACK`])
    /// apart at the link frames `frames`: then rapier could report no pair.
    fn clear_by_bounds(&self, frames: &[Mat4; 7]) -> bool {
        let clearance = self.margin + BOUND_SLACK;
        let mut ends = [(Vec3::zeros(), Vec3::zeros()); PARTS];
        for (end, bound) in ends.iter_mut().zip(&self.bounds) {
            let (r, t) = (rotation(&frames[bound.frame]), translation(&frames[bound.frame]));
            *end = (r * bound.a + t, r * bound.b + t);
        }
        // Above the table top and inside its sides, a part's distance to the slab is its height.
        let reach = TABLE_HALF_SIDE - clearance;
        let above = |i: usize| {
            let ((a, b), radius) = (ends[i], self.bounds[i].radius);
            let inside = [a, b].iter().all(|p| p.x.abs() <= reach - radius && p.y.abs() <= reach - radius);
            inside && a.z.min(b.z) - radius - self.table_top >= clearance
        };
        self.on_table.iter().all(|&i| above(i))
            && self.pairs.iter().all(|&(i, j)| {
                let ((a1, b1), (a2, b2)) = (ends[i], ends[j]);
                segment_distance(&a1, &b1, &a2, &b2) - self.bounds[i].radius - self.bounds[j].radius >= clearance
            })
    }

    /// Part index of a collider (every collider of the world carries it as user data).
    fn part(&self, handle: ColliderHandle) -> usize {
        self.colliders.get(handle).map_or(TABLE, |c| c.user_data as usize)
    }

    /// Exact distance between two colliders (parry's query on the f32 shapes).
    fn distance(&self, a: ColliderHandle, b: ColliderHandle) -> Option<f64> {
        let (ca, cb) = (self.colliders.get(a)?, self.colliders.get(b)?);
        let d = rapier3d::parry::query::distance(ca.position(), ca.shape(), cb.position(), cb.shape()).ok()?;
        Some(f64::from(d.distance))
    }

    /// All pairs of parts closer than the margin at `q`, as sorted `(proximal, distal)` part
    /// indices (0 the table, 1–6 the links, 7 the camera, 8 the held object).
    ///
    /// rapier's broad phase (AABBs grown by the margin) and its filters (collision groups, active
    /// collision types) pick the candidate pairs; parry's exact distance decides, because rapier's
    /// contact manifolds measure the gap along the contact normal, which can be short by a few
    /// tenths of a millimetre.
    fn colliding_pairs(&mut self, frames: &[Mat4; 7]) -> Vec<(usize, usize)> {
        self.update(frames);
        let mut pairs: Vec<(usize, usize)> = self
            .narrow_phase
            .contact_pairs()
            .filter(|pair| self.distance(pair.collider1, pair.collider2).is_some_and(|d| d < self.margin))
            .map(|pair| {
                let (a, b) = (self.part(pair.collider1), self.part(pair.collider2));
                (a.min(b), a.max(b))
            })
            .collect();
        pairs.sort_unstable();
        pairs
    }

    /// The first colliding pair at joint positions `q` (table contacts first, then by link), as
    /// "link 4 (wrist 1) hits the table", or None if every tested pair is at least the margin
    /// apart. Non-finite joints cannot be placed and are reported as a collision.
    pub fn check(&mut self, q: &[f64; 6]) -> Option<String> {
        self.check_frames(q, &joint_frames(q))
    }

    /// [`Self::check`] with the link frames of `q` already computed ([`joint_frames`]).
    pub fn check_frames(&mut self, q: &[f64; 6], frames: &[Mat4; 7]) -> Option<String> {
        if q.iter().any(|x| !x.is_finite()) {
            return Some(format!("cannot place the arm at non-finite joint positions {q:?}"));
        }
        if self.clear_by_bounds(frames) {
            return None;
        }
        self.colliding_pairs(frames)
            .first()
            .map(|&(proximal, distal)| format!("{} hits {}", PART_NAMES[distal], PART_NAMES[proximal]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::default_hand_eye;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    const HOME: [f64; 6] = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0];
    /// Upper arm horizontal, forearm pointing straight down: the wrist goes below the table.
    const WRIST_IN_TABLE: [f64; 6] = [0.0, 0.0, FRAC_PI_2, 0.0, FRAC_PI_2, 0.0];
    /// Upper arm up, elbow folded by 172°: the forearm comes down onto the shoulder column.
    const FOLDED: [f64; 6] = [0.0, -FRAC_PI_2, 3.0, FRAC_PI_2, 0.0, 0.0];

    fn world() -> CollisionWorld {
        CollisionWorld::new(&CollisionConfig::default(), &default_hand_eye()).unwrap()
    }

    #[test]
    fn home_is_collision_free() {
        assert_eq!(world().check(&HOME), None);
    }

    #[test]
    fn wrist_in_the_table_names_the_table() {
        let msg = world().check(&WRIST_IN_TABLE).expect("the wrist is below the table");
        assert!(msg.ends_with("hits the table"), "{msg}");
    }

    #[test]
    fn folded_elbow_hits_the_shoulder_or_upper_arm() {
        let mut w = world();
        let msg = w.check(&FOLDED).expect("the folded arm collides with itself");
        assert_eq!(msg, "link 3 (forearm) hits link 1 (shoulder)");
        assert!(w.colliding_pairs(&joint_frames(&FOLDED)).iter().all(|&(a, _)| a != TABLE), "{:?}", w.colliding_pairs(&joint_frames(&FOLDED)));
    }

    #[test]
    fn default_collision_types_miss_the_kinematic_fixed_table_contact() {
        // The trap the module avoids: with rapier's defaults the wrist passes through the table.
        let config = CollisionConfig::default();
        let mut w = CollisionWorld::with_collision_types(&config, &default_hand_eye(), ActiveCollisionTypes::default()).unwrap();
        assert_eq!(w.check(&WRIST_IN_TABLE), None);
    }

    #[test]
    fn world_follows_the_arm_back_and_forth() {
        let mut w = world();
        assert!(w.check(&WRIST_IN_TABLE).is_some());
        assert_eq!(w.check(&HOME), None);
        assert!(w.check(&FOLDED).is_some());
        assert_eq!(w.check(&HOME), None);
    }

    #[test]
    fn lowering_the_table_clears_it() {
        let config = CollisionConfig { table_height: -1.0, ..CollisionConfig::default() };
        let mut w = CollisionWorld::new(&config, &default_hand_eye()).unwrap();
        assert!(w.check(&WRIST_IN_TABLE).is_none_or(|m| !m.contains("table")));
    }

    #[test]
    fn bad_config_and_non_finite_joints_are_refused() {
        let config = CollisionConfig { margin: -0.1, ..CollisionConfig::default() };
        assert!(CollisionWorld::new(&config, &default_hand_eye()).unwrap_err().contains("margin"));
        let link_radii = [0.06, 0.0, 0.05, 0.045, 0.045, 0.045];
        let config = CollisionConfig { link_radii, ..CollisionConfig::default() };
        assert!(CollisionWorld::new(&config, &default_hand_eye()).unwrap_err().contains("radii"));
        assert!(world().check(&[f64::NAN; 6]).unwrap().contains("non-finite"));
    }

    /// Exact distance between two parts at the last checked `q`, if the world has both.
    fn part_distance(w: &CollisionWorld, a: usize, b: usize) -> Option<f64> {
        let find = |part: usize| w.colliders.iter().find(|(_, c)| c.user_data as usize == part).map(|(h, _)| h);
        w.distance(find(a)?, find(b)?)
    }

    /// The default world with a held box of half-extents `h` centred at `p` in the flange frame.
    fn holding(p: Vec3, h: Vec3) -> CollisionWorld {
        let mut pose = Mat4::identity();
        pose.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
        let config = CollisionConfig { held: Some(HeldBox { pose, half_extents: h }), ..CollisionConfig::default() };
        CollisionWorld::new(&config, &default_hand_eye()).unwrap()
    }

    #[test]
    fn a_held_box_reports_the_links_it_meets_but_not_the_gripper_or_the_table() {
        // A box 0.2 m long in front of the gripper at home: clear of the arm.
        assert_eq!(holding(Vec3::new(0.0, 0.0, 0.2), Vec3::new(0.05, 0.05, 0.1)).check(&HOME), None);
        // The same box moved onto the shoulder, seen from the flange at home.
        let frames = joint_frames(&HOME);
        let shoulder = fusionservo_core::se3::inverse(&frames[6]) * frames[1].column(3).into_owned();
        let mut w = holding(shoulder.xyz(), Vec3::new(0.03, 0.03, 0.03));
        let msg = w.check(&HOME).expect("the box is inside the shoulder");
        assert!(msg.starts_with("the held object hits link"), "{msg}");
        // Through the table, and around the gripper: neither is a collision of the held object.
        let mut deep = holding(Vec3::new(0.0, 0.0, 0.05), Vec3::new(0.04, 0.04, 0.04));
        let pairs = deep.colliding_pairs(&joint_frames(&WRIST_IN_TABLE));
        assert!(part_distance(&deep, TABLE, HELD).unwrap() < 1e-6, "the box is in the table");
        assert!(!pairs.contains(&(TABLE, HELD)) && !pairs.contains(&(6, HELD)) && !pairs.contains(&(CAMERA, HELD)), "{pairs:?}");
        let bad = CollisionConfig {
            held: Some(HeldBox { pose: Mat4::identity(), half_extents: Vec3::new(0.1, 0.0, 0.1) }),
            ..CollisionConfig::default()
        };
        assert!(CollisionWorld::new(&bad, &default_hand_eye()).unwrap_err().contains("held box half-extents"));
    }

    #[test]
    fn the_bounds_skip_rapier_at_home_and_never_at_a_contact() {
        let w = world();
        assert!(w.clear_by_bounds(&joint_frames(&HOME)));
        assert!(!w.clear_by_bounds(&joint_frames(&WRIST_IN_TABLE)) && !w.clear_by_bounds(&joint_frames(&FOLDED)));
    }

    #[test]
    fn segment_distance_of_known_cases() {
        let v = Vec3::new;
        // Crossing at right angles 0.3 apart; parallel and overlapping; end to end along a line; a point.
        assert!((segment_distance(&v(-1., 0., 0.), &v(1., 0., 0.), &v(0., -1., 0.3), &v(0., 1., 0.3)) - 0.3).abs() < 1e-15);
        assert!((segment_distance(&v(0., 0., 0.), &v(2., 0., 0.), &v(1., 0.5, 0.), &v(3., 0.5, 0.)) - 0.5).abs() < 1e-15);
        assert!((segment_distance(&v(0., 0., 0.), &v(1., 0., 0.), &v(1.5, 0., 0.), &v(2., 0., 0.)) - 0.5).abs() < 1e-15);
        assert!((segment_distance(&v(0., 0., 1.), &v(0., 0., 1.), &v(-1., 0., 0.), &v(1., 0., 0.)) - 1.0).abs() < 1e-15);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn segment_distance_is_the_sampled_minimum(p in proptest::array::uniform12(-1.0f64..1.0)) {
            let v = |k: usize| Vec3::new(p[k], p[k + 1], p[k + 2]);
            let (p1, q1, p2, q2) = (v(0), v(3), v(6), v(9));
            let d = segment_distance(&p1, &q1, &p2, &q2);
            let n = 200;
            let sampled = (0..=n)
                .flat_map(|i| (0..=n).map(move |j| (i as f64 / n as f64, j as f64 / n as f64)))
                .map(|(s, t)| ((p1 + (q1 - p1) * s) - (p2 + (q2 - p2) * t)).norm())
                .fold(f64::INFINITY, f64::min);
            // Never above the true minimum; the grid's minimum is within its spacing of it.
            prop_assert!(d <= sampled + 1e-12 && sampled - d <= 2.0 * 2.0 * 3f64.sqrt() / n as f64, "{} against {}", d, sampled);
        }

        #[test]
        fn a_box_bound_contains_the_box(p in proptest::array::uniform6(-1.0f64..1.0), h in proptest::array::uniform3(0.01f64..0.2)) {
            let pose = fusionservo_core::se3::pose_to_matrix(&fusionservo_core::Vec6::from_column_slice(&p));
            let half = Vec3::new(h[0], h[1], h[2]);
            let b = Bound::of_box(CAMERA, &pose, &half);
            for corner in 0..8 {
                let local = Vec3::new(
                    if corner & 1 == 0 { -h[0] } else { h[0] },
                    if corner & 2 == 0 { -h[1] } else { h[1] },
                    if corner & 4 == 0 { -h[2] } else { h[2] },
                );
                let x = rotation(&pose) * local + translation(&pose);
                prop_assert!(segment_distance(&x, &x, &b.a, &b.b) <= b.radius * (1.0 + 1e-12));
            }
        }

        #[test]
        fn a_pose_the_bounds_clear_has_no_pair_within_the_margin(
            qs in proptest::collection::vec(proptest::array::uniform6(-PI..PI), 4)
        ) {
            for mut w in [world(), holding(Vec3::new(0.0, 0.0, 0.15), Vec3::new(0.05, 0.03, 0.1))] {
                for q in &qs {
                    let frames = joint_frames(q);
                    if w.clear_by_bounds(&frames) {
                        prop_assert!(w.colliding_pairs(&frames).is_empty(), "{:?}", w.colliding_pairs(&frames));
                    }
                }
            }
        }

        #[test]
        fn adjacent_links_never_report(q in proptest::array::uniform6(-PI..PI)) {
            let mut w = world();
            for (a, b) in w.colliding_pairs(&joint_frames(&q)) {
                prop_assert!(!SKIPPED_PAIRS.contains(&(a, b)), "skipped pair ({a}, {b}) reported");
            }
        }

        #[test]
        fn every_pair_within_the_margin_is_reported(
            qs in proptest::collection::vec(proptest::array::uniform6(-PI..PI), 4)
        ) {
            // One world through several poses: the broad phase must follow every jump.
            let mut w = holding(Vec3::new(0.0, 0.0, 0.15), Vec3::new(0.05, 0.03, 0.1));
            let margin = CollisionConfig::default().margin;
            for q in &qs {
                let reported = w.colliding_pairs(&joint_frames(q));
                for a in 0..PARTS {
                    for b in a + 1..PARTS {
                        if !SKIPPED_PAIRS.contains(&(a, b)) {
                            let Some(d) = part_distance(&w, a, b) else { continue };
                            prop_assert_eq!(reported.contains(&(a, b)), d < margin, "pair ({}, {}) at {} m", a, b, d);
                        }
                    }
                }
            }
        }
    }
}
