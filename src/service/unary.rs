//! The unary handlers: Robots, Kinematics, Redundancy, Worlds.

use std::sync::Arc;

use tonic::{Request, Response, Status};

use super::State;
use super::convert as cv;
use super::error::Error;
use super::pb;
use crate::access::{Permission, Principal, WorldAccess, WorldScope};
use crate::cancel::Cancel;
use crate::kinematics::{
    Branch, IkTarget, augmented_jacobian, base_from_tool, condition_number, elbow_angle,
    forward_kinematics,
};
use crate::math::Real;
use crate::redundancy::{
    ArcSet, Command, PathSettings, PlanError, PlaneArcs, Resolver, joint_limit_arcs,
    plan_path_with, plane_safe_arcs,
};
use crate::robot::{ArmModel, CommandMode, ReferenceDirection};
use crate::world::World;
use crate::world::environment::plane_in_base;

/// The unary services over the shared state.
#[derive(Debug, Clone)]
pub(crate) struct Handlers(pub(crate) Arc<State>);

fn robot_info(m: &ArmModel, command: CommandMode) -> pb::RobotInfo {
    let s = m.spec();
    let r = m.link_radii();
    let map = m.joint_map();
    pb::RobotInfo {
        name: m.name().to_owned(),
        dh: s
            .dh
            .iter()
            .map(|d| pb::DhRow {
                a: d.a,
                alpha: d.alpha,
                d: d.d,
            })
            .collect(),
        lower_limits: m.lower().to_vec(),
        upper_limits: m.upper().to_vec(),
        velocity_limits: m.velocity_limits().to_vec(),
        upper_arm_radius: r.upper_arm,
        forearm_radius: r.forearm,
        hand_radius: r.hand,
        d_bs: m.d_bs(),
        d_se: m.d_se(),
        d_ew: m.d_ew(),
        d_wf: m.d_wf(),
        world_from_base: Some(cv::pose_out(m.world_from_base())),
        flange_from_tool: Some(cv::pose_out(m.flange_from_tool())),
        reference: Some(pb::ReferenceDirection {
            kind: Some(match m.reference() {
                ReferenceDirection::Conventional => pb::reference_direction::Kind::Conventional(
                    pb::reference_direction::Conventional {},
                ),
                ReferenceDirection::Stereographic { e_t, e_r } => {
                    pb::reference_direction::Kind::Stereographic(
                        pb::reference_direction::Stereographic {
                            e_t: Some(cv::vec3_out(e_t)),
                            e_r: Some(cv::vec3_out(e_r)),
                        },
                    )
                }
            }),
        }),
        joint_offset: map.offset.to_vec(),
        joint_sign: map.sign.to_vec(),
        exclusive: command == CommandMode::Exclusive,
    }
}

#[tonic::async_trait]
impl pb::robots_server::Robots for Handlers {
    async fn list_robots(
        &self,
        request: Request<pb::ListRobotsRequest>,
    ) -> Result<Response<pb::ListRobotsResponse>, Status> {
        // A token sees the robots it may use, and no others.
        let who = self.0.principal(request.metadata())?;
        Ok(Response::new(pb::ListRobotsResponse {
            robots: self
                .0
                .catalogue
                .robots()
                .iter()
                .filter(|m| who.may(Permission::Use, m.name()))
                .map(|m| robot_info(m, self.0.catalogue.command_mode(m.name())))
                .collect(),
        }))
    }

    async fn describe_robot(
        &self,
        request: Request<pb::DescribeRobotRequest>,
    ) -> Result<Response<pb::RobotInfo>, Status> {
        let r = request.get_ref();
        self.0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let m = self.0.robot(&r.robot)?;
        Ok(Response::new(robot_info(
            m,
            self.0.catalogue.command_mode(&r.robot),
        )))
    }
}

#[tonic::async_trait]
impl pb::kinematics_server::Kinematics for Handlers {
    async fn forward_kinematics(
        &self,
        request: Request<pb::ForwardKinematicsRequest>,
    ) -> Result<Response<pb::ForwardKinematicsResponse>, Status> {
        let r = request.get_ref();
        self.0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        self.0.robot(&r.robot)?;
        let limits = &self.0.config.limits;
        self.0.check_limit(
            "batch length",
            limits.max_batch_length,
            r.configurations.len(),
        )?;
        let fk = |state: &State, r: &pb::ForwardKinematicsRequest, cancel: &Cancel| {
            let m = state.robot(&r.robot)?;
            r.configurations
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    stop_if_cancelled(cancel, i)?;
                    let q = cv::joints(&format!("configurations[{i}].q"), m, &c.q)?;
                    Ok(pb::FkResult {
                        base_from_flange: Some(cv::pose_out(&forward_kinematics(m, &q))),
                        base_from_tool: Some(cv::pose_out(&base_from_tool(m, &q))),
                        alpha: elbow_angle(m, &q),
                        branch: u32::from(Branch::of(&q).index()),
                    })
                })
                .collect::<Result<Vec<_>, Error>>()
        };
        // FK is ~0.1 µs: small batches are answered in place, large ones on the pool.
        let results = if r.configurations.len() <= INLINE_BATCH {
            fk(&self.0, r, &Cancel::never())?
        } else {
            let (metadata, _, r) = request.into_parts();
            let state = self.0.clone();
            self.0
                .compute(&metadata, move |c| fk(&state, &r, c))
                .await?
        };
        Ok(Response::new(pb::ForwardKinematicsResponse { results }))
    }

    async fn inverse_kinematics(
        &self,
        request: Request<pb::InverseKinematicsRequest>,
    ) -> Result<Response<pb::InverseKinematicsResponse>, Status> {
        let r = request.get_ref();
        self.0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let m = self.0.robot(&r.robot)?;
        let pose = cv::pose("base_from_flange", r.base_from_flange.as_ref())?;
        let alpha = cv::finite("alpha", r.alpha)?;
        let only = r.branch.map(|b| cv::branch("branch", b)).transpose()?;
        let target = match IkTarget::new(m, &pose) {
            Ok(t) => t,
            Err(e) => {
                return Ok(Response::new(pb::InverseKinematicsResponse {
                    reachable: false,
                    reason: e.to_string(),
                    solutions: Vec::new(),
                }));
            }
        };
        let branches: Vec<Branch> = match only {
            Some(b) => vec![b],
            None => Branch::ALL.to_vec(),
        };
        let solutions = branches
            .into_iter()
            .map(|b| {
                let s = target.solve_branch(m, alpha, b);
                pb::IkSolution {
                    branch: u32::from(b.index()),
                    q: cv::joints_out(m, &s.q),
                    within_limits: m.within_limits(&s.q),
                    singular: s.singular.any(),
                }
            })
            .collect();
        Ok(Response::new(pb::InverseKinematicsResponse {
            reachable: true,
            reason: String::new(),
            solutions,
        }))
    }

    async fn elbow_angle(
        &self,
        request: Request<pb::ElbowAngleRequest>,
    ) -> Result<Response<pb::ElbowAngleResponse>, Status> {
        let r = request.get_ref();
        self.0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let m = self.0.robot(&r.robot)?;
        let q = cv::joints("q", m, &r.q)?;
        Ok(Response::new(pb::ElbowAngleResponse {
            alpha: elbow_angle(m, &q),
        }))
    }

    async fn jacobian(
        &self,
        request: Request<pb::JacobianRequest>,
    ) -> Result<Response<pb::JacobianResponse>, Status> {
        let r = request.get_ref();
        self.0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let m = self.0.robot(&r.robot)?;
        let q = cv::joints("q", m, &r.q)?;
        let j = augmented_jacobian(m, &q);
        let rows = (0..7)
            .flat_map(|i| (0..7).map(move |k| (i, k)))
            .map(|(i, k)| j[(i, k)])
            .collect();
        Ok(Response::new(pb::JacobianResponse {
            rows,
            condition_number: condition_number(&j),
        }))
    }
}

/// The model, world snapshot and settings of a redundancy request.
fn setup<'s>(
    state: &'s State,
    who: &Principal,
    robot: &str,
    world: &str,
    options: Option<&pb::ResolverOptions>,
) -> Result<
    (
        &'s ArmModel,
        Arc<World>,
        crate::redundancy::ResolverSettings,
    ),
    Error,
> {
    let m = state.robot(robot)?;
    let w = state.world_for(who, robot, world)?;
    let s = cv::settings(&state.config.resolver, options)?;
    Ok((m, w, s))
}

#[tonic::async_trait]
impl pb::redundancy_server::Redundancy for Handlers {
    async fn safe_arcs(
        &self,
        request: Request<pb::SafeArcsRequest>,
    ) -> Result<Response<pb::SafeArcsResponse>, Status> {
        let r = request.get_ref();
        let who = self
            .0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let (m, world, settings) = setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        let pose = cv::pose("base_from_flange", r.base_from_flange.as_ref())?;
        let mut out = pb::SafeArcsResponse {
            outcome: pb::Outcome::Ok as i32,
            world_version: world.version(),
            ..Default::default()
        };
        let Ok(target) = IkTarget::new(m, &pose) else {
            out.outcome = pb::Outcome::Unreachable as i32;
            return Ok(Response::new(out));
        };
        let planes: Vec<_> = world
            .planes()
            .iter()
            .map(|p| plane_in_base(p, m.world_from_base()))
            .collect();
        let tool = (pose * m.flange_from_tool()).translation.vector;
        let plane_set =
            match plane_safe_arcs(m, &target.circle, tool, &planes, settings.safety_distance)
                .map_err(|e| Error::Internal(e.to_string()))?
            {
                PlaneArcs::Arcs(set) => set,
                PlaneArcs::FixedPointUnsafe(_) => {
                    out.outcome = pb::Outcome::WristUnsafe as i32;
                    return Ok(Response::new(out));
                }
            };
        out.plane_arcs = cv::arcs_out(&plane_set);
        out.branches = Branch::ALL
            .iter()
            .map(|&b| {
                let joints = joint_limit_arcs(m, &target, b, &settings.joint_limits)
                    .unwrap_or_else(|_| ArcSet::empty());
                pb::BranchArcs {
                    branch: u32::from(b.index()),
                    joint_arcs: cv::arcs_out(&joints),
                    safe_arcs: cv::arcs_out(&plane_set.intersection(&joints)),
                }
            })
            .collect();
        Ok(Response::new(out))
    }

    async fn resolve(
        &self,
        request: Request<pb::ResolveRequest>,
    ) -> Result<Response<pb::ResolveResponse>, Status> {
        let r = request.get_ref();
        let who = self
            .0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let (m, world, settings) = setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        let mut command = command_in("", r.base_from_flange.as_ref(), r.dt, r.preferred_alpha)?;
        command.measured = cv::measured("measured", m, &r.measured)?;
        let mut resolver = resolver_from(m, settings, r.state.as_ref())?;
        let s = resolver
            .step(&world, &command)
            .map_err(|e| Error::invalid("request", e.to_string()))?;
        Ok(Response::new(pb::ResolveResponse {
            solution: Some(cv::solution_out(m, &s)),
            state: resolver.state().map(|s| cv::state_out(m, s)),
        }))
    }

    async fn resolve_batch(
        &self,
        request: Request<pb::ResolveBatchRequest>,
    ) -> Result<Response<pb::ResolveBatchResponse>, Status> {
        let r = request.get_ref();
        let who = self
            .0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        self.0.check_limit(
            "batch length",
            self.0.config.limits.max_batch_length,
            r.commands.len(),
        )?;
        let (metadata, _, r) = request.into_parts();
        let state = self.0.clone();
        let out = self
            .0
            .compute(&metadata, move |cancel| {
                resolve_batch(&state, &who, &r, cancel)
            })
            .await?;
        Ok(Response::new(out))
    }

    async fn plan_path(
        &self,
        request: Request<pb::PlanPathRequest>,
    ) -> Result<Response<pb::PlanPathResponse>, Status> {
        let r = request.get_ref();
        let who = self
            .0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let (_, _, settings) = setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        let limits = &self.0.config.limits;
        self.0
            .check_limit("path length", limits.max_path_length, r.waypoints.len())?;
        let samples = match r.samples {
            0 => PathSettings::default().samples,
            k if (8..=65536).contains(&k) => k as usize,
            k => {
                return Err(Error::invalid(
                    "samples",
                    format!("must be 0 (default) or in 8..=65536, got {k}"),
                )
                .into());
            }
        };
        self.0.check_limit(
            "path samples (waypoints × samples)",
            limits.max_path_samples,
            r.waypoints.len().saturating_mul(samples),
        )?;
        self.0.check_limit(
            "path transitions (Σ samples × samples within each step's α budget)",
            limits.max_path_transitions,
            path_transitions(&r.waypoints, samples, settings.alpha_rate),
        )?;
        let (metadata, _, r) = request.into_parts();
        let state = self.0.clone();
        let out = self
            .0
            .compute(&metadata, move |cancel| {
                plan_path_request(&state, &who, &r, samples, cancel)
            })
            .await?;
        Ok(Response::new(out))
    }
}

/// Batches up to this long run in place; longer ones go to the compute pool.
const INLINE_BATCH: usize = 256;

/// `Err(DeadlineExceeded)` every 64th item once `cancel` is cancelled.
fn stop_if_cancelled(cancel: &Cancel, i: usize) -> Result<(), Error> {
    if i.is_multiple_of(64) && cancel.is_cancelled() {
        Err(Error::DeadlineExceeded { elapsed_ms: 0 })
    } else {
        Ok(())
    }
}

/// An upper estimate of the path planner's dynamic-programme transitions: per waypoint after
/// the first, the samples times the samples within that step's α budget (at most all of them).
fn path_transitions(waypoints: &[pb::PathPoint], samples: usize, alpha_rate: Real) -> usize {
    let step = 2.0 * std::f64::consts::PI / samples as Real;
    waypoints
        .iter()
        .skip(1)
        .map(|w| {
            let budget = alpha_rate * w.dt;
            let within = if budget.is_finite() && budget >= 0.0 {
                ((2.0 * budget / step).floor() + 1.0).min(samples as Real) as usize
            } else {
                samples
            };
            samples.saturating_mul(within)
        })
        .fold(0usize, usize::saturating_add)
}

fn resolve_batch(
    state: &State,
    who: &Principal,
    r: &pb::ResolveBatchRequest,
    cancel: &Cancel,
) -> Result<pb::ResolveBatchResponse, Error> {
    let (m, world, settings) = setup(state, who, &r.robot, &r.world, r.options.as_ref())?;
    let commands = r
        .commands
        .iter()
        .enumerate()
        .map(|(i, c)| {
            command_in(
                &format!("commands[{i}]."),
                c.base_from_flange.as_ref(),
                c.dt,
                c.preferred_alpha,
            )
        })
        .collect::<Result<Vec<_>, Error>>()?;
    let mut resolver = resolver_from(m, settings, r.state.as_ref())?;
    let mut solutions = Vec::with_capacity(commands.len());
    for (i, c) in commands.iter().enumerate() {
        stop_if_cancelled(cancel, i)?;
        let s = resolver
            .step(&world, c)
            .map_err(|e| Error::Internal(e.to_string()))?;
        solutions.push(cv::solution_out(m, &s));
    }
    Ok(pb::ResolveBatchResponse {
        solutions,
        state: resolver.state().map(|s| cv::state_out(m, s)),
    })
}

fn plan_path_request(
    state: &State,
    who: &Principal,
    r: &pb::PlanPathRequest,
    samples: usize,
    cancel: &Cancel,
) -> Result<pb::PlanPathResponse, Error> {
    let (m, world, settings) = setup(state, who, &r.robot, &r.world, r.options.as_ref())?;
    let mut commands = Vec::with_capacity(r.waypoints.len());
    for (i, w) in r.waypoints.iter().enumerate() {
        stop_if_cancelled(cancel, i)?;
        let p = cv::pose(
            &format!("waypoints[{i}].base_from_flange"),
            w.base_from_flange.as_ref(),
        )?;
        let dt = if i == 0 {
            w.dt
        } else {
            positive_dt(&format!("waypoints[{i}].dt"), w.dt)?
        };
        commands.push((p, dt));
    }
    let start = if r.start.is_empty() {
        None
    } else {
        Some(cv::joints("start", m, &r.start)?)
    };
    let path = PathSettings {
        samples,
        ..PathSettings::default()
    };
    let plan = plan_path_with(
        m,
        &world,
        &commands,
        &settings,
        &path,
        start.as_ref(),
        cancel,
        &mut |_, _, _| {},
    )
    .map_err(|e| match e {
        PlanError::Invalid(e) => Error::invalid("waypoints", e.to_string()),
        PlanError::Cancelled(_) => Error::DeadlineExceeded { elapsed_ms: 0 },
    })?;
    drop(commands);
    Ok(pb::PlanPathResponse {
        branch: plan.branch.map(|b| u32::from(b.index())),
        waypoints: plan
            .waypoints
            .iter()
            .map(|w| pb::WaypointResult {
                outcome: cv::outcome_out(w.outcome) as i32,
                q: w.q.map(|q| cv::joints_out(m, &q)).unwrap_or_default(),
                alpha: w.alpha,
                min_clearance: w.min_clearance.as_ref().map(cv::min_clearance_out),
            })
            .collect(),
        world_version: world.version(),
    })
}

/// A time step: finite and > 0 seconds.
/// A resolver command from its message fields; `prefix` (e.g. `commands[3].`) goes before
/// each field name in errors.
fn command_in(
    prefix: &str,
    pose: Option<&pb::Pose>,
    dt: Real,
    preferred_alpha: Option<Real>,
) -> Result<Command, Error> {
    Ok(Command {
        base_from_flange: cv::pose(&format!("{prefix}base_from_flange"), pose)?,
        dt: positive_dt(&format!("{prefix}dt"), dt)?,
        preferred_alpha: preferred_alpha
            .map(|a| cv::finite(&format!("{prefix}preferred_alpha"), a))
            .transpose()?,
        measured: None,
    })
}

/// A resolver for a stateless call, continuing from the state the caller passed back.
fn resolver_from<'m>(
    m: &'m crate::robot::ArmModel,
    settings: crate::redundancy::ResolverSettings,
    state: Option<&pb::SessionState>,
) -> Result<Resolver<'m>, Error> {
    let prior = state.map(|s| cv::state("state", m, s)).transpose()?;
    let mut resolver =
        Resolver::new(m, settings).map_err(|e| Error::invalid("options", e.to_string()))?;
    resolver.set_state(prior);
    Ok(resolver)
}

pub(crate) fn positive_dt(field: &str, dt: Real) -> Result<Real, Error> {
    if dt.is_finite() && dt > 0.0 {
        Ok(dt)
    } else {
        Err(Error::invalid(
            field,
            format!("must be finite and > 0 s, got {dt}"),
        ))
    }
}

/// Applies an update message to world `name` (its current content in `world`) through the one
/// [`WorldEdit`](crate::world::WorldEdit) every door uses. The cost limits are checked first:
/// obstacles per world, points per hull, triangles per mesh, and the geometry memory of all
/// worlds together; on any error the world is unchanged.
pub(crate) fn apply_update(
    state: &State,
    name: &str,
    world: &mut World,
    u: &pb::UpdateWorldRequest,
    prefix: &str,
) -> Result<(), Error> {
    let limits = &state.config.limits;
    let edit = cv::world_edit(prefix, u)?;
    let total = edit.obstacle_count_after(world);
    if total > limits.max_obstacles_per_world {
        return Err(Error::ResourceExhausted {
            limit: "obstacles per world",
            max: limits.max_obstacles_per_world,
            requested: total,
        });
    }
    let mut added = 0usize;
    // Replacements are new geometry too (what they replace is still counted: conservative).
    for o in edit.add_obstacles.iter().chain(&edit.replace_obstacles) {
        use crate::world::ObstacleShape as S;
        match &o.shape {
            S::ConvexHull { points } => {
                state.check_limit(
                    "points per convex hull",
                    limits.max_hull_points,
                    points.len(),
                )?;
            }
            S::TriMesh { indices, .. } => {
                state.check_limit(
                    "triangles per tri_mesh",
                    limits.max_mesh_triangles,
                    indices.len(),
                )?;
            }
            _ => {}
        }
        added = added.saturating_add(super::geometry_bytes(&o.shape));
    }
    let kept = if edit.clear_obstacles {
        0
    } else {
        super::world_bytes(world)
    };
    let others = state.worlds.bytes_except(name);
    state.check_limit(
        "world geometry bytes (all worlds)",
        limits.max_world_bytes,
        others.saturating_add(kept).saturating_add(added),
    )?;
    edit.apply(world).map_err(|e| cv::edit_error(prefix, e, u))
}

fn world_info(name: &str, w: &World, scope: &WorldScope) -> pb::WorldInfo {
    pb::WorldInfo {
        world: name.to_owned(),
        version: w.version(),
        planes: w.planes().len() as u32,
        obstacles: w.scene().len() as u32,
        geometry: None,
        robots: scope.robots().map(str::to_owned).collect(),
    }
}

#[tonic::async_trait]
impl pb::worlds_server::Worlds for Handlers {
    async fn put_world(
        &self,
        request: Request<pb::PutWorldRequest>,
    ) -> Result<Response<pb::WorldInfo>, Status> {
        let who = self.0.principal(request.metadata())?;
        let (metadata, _, r) = request.into_parts();
        if r.world.is_empty() {
            return Err(Error::invalid("world", "must be a non-empty name").into());
        }
        let scope = world_scope(&self.0, &r.robots)?;
        // Building hulls and meshes grows with the request: on the compute pool.
        let state = self.0.clone();
        let info = self
            .0
            .compute(&metadata, move |_| put_world(&state, &who, r, scope))
            .await?;
        Ok(Response::new(info))
    }

    async fn update_world(
        &self,
        request: Request<pb::UpdateWorldRequest>,
    ) -> Result<Response<pb::WorldInfo>, Status> {
        let who = self.0.principal(request.metadata())?;
        let (metadata, _, r) = request.into_parts();
        let entry = self.0.worlds.get(&r.world)?;
        let state = self.0.clone();
        let info = self
            .0
            .compute(&metadata, move |_| {
                let ((), w) = state.worlds.update_entry(
                    &entry,
                    &r.world,
                    state.world_check(&who, WorldAccess::Edit, &r.world),
                    |w| apply_update(&state, &r.world, w, &r, ""),
                )?;
                audit_world(&who, "update", &r.world, w.version());
                Ok(world_info(&r.world, &w, &entry.scope()))
            })
            .await?;
        Ok(Response::new(info))
    }

    async fn delete_world(
        &self,
        request: Request<pb::DeleteWorldRequest>,
    ) -> Result<Response<pb::DeleteWorldResponse>, Status> {
        let who = self.0.principal(request.metadata())?;
        let name = &request.get_ref().world;
        let version = self
            .0
            .worlds
            .delete(name, self.0.world_check(&who, WorldAccess::Edit, name))?;
        audit_world(&who, "delete", name, version);
        // Sessions may still hold the last snapshot; otherwise its memory goes back to the
        // system now rather than staying in the allocator's free lists.
        // Trimming walks the allocator's heaps: not on a thread that carries streams.
        tokio::task::spawn_blocking(super::release_memory);
        Ok(Response::new(pb::DeleteWorldResponse {}))
    }

    async fn get_world(
        &self,
        request: Request<pb::GetWorldRequest>,
    ) -> Result<Response<pb::WorldInfo>, Status> {
        let who = self.0.principal(request.metadata())?;
        let (metadata, _, r) = request.into_parts();
        let entry = self.0.worlds.get(&r.world)?;
        let scope = entry.scope();
        self.0.world_check(&who, WorldAccess::Read, &r.world)(&scope)?;
        let w = entry.load();
        let mut info = world_info(&r.world, &w, &scope);
        if r.include_geometry {
            // Copying a large world into a message is work that grows with it.
            let g = self
                .0
                .compute(&metadata, move |_| Ok(cv::geometry_out(&w)))
                .await?;
            info.geometry = Some(g);
        }
        Ok(Response::new(info))
    }
}

/// Creates or replaces world `r.world` (on the compute pool).
fn put_world(
    state: &State,
    who: &Principal,
    r: pb::PutWorldRequest,
    scope: Option<WorldScope>,
) -> Result<pb::WorldInfo, Error> {
    let update = pb::UpdateWorldRequest {
        world: r.world.clone(),
        add_obstacles: r.obstacles,
        replace_planes: true,
        planes: r.planes,
        clear_obstacles: true,
        replace_obstacles: Vec::new(),
    };
    let w = state.worlds.put(
        &r.world,
        scope,
        state.world_check(who, WorldAccess::Edit, &r.world),
        || {
            let mut w = World::new();
            apply_update(state, &r.world, &mut w, &update, "")?;
            Ok(w)
        },
    )?;
    let entry = state.worlds.get(&r.world)?;
    audit_world(who, "put", &r.world, w.version());
    Ok(world_info(&r.world, &w, &entry.scope()))
}

/// A world's declared robots: each must be in the catalogue. Empty: `None` (keep an existing
/// world's scope; a new world belongs to every robot).
fn world_scope(state: &State, robots: &[String]) -> Result<Option<WorldScope>, Error> {
    for (i, r) in robots.iter().enumerate() {
        state.robot(r).map_err(|_| {
            Error::invalid(
                format!("robots[{i}]"),
                format!("unknown robot {}", super::error::echo(r)),
            )
        })?;
    }
    Ok((!robots.is_empty()).then(|| WorldScope::new(robots.iter().cloned())))
}

/// The audit line of a world change.
pub(crate) fn audit_world(who: &Principal, change: &str, world: &str, version: u64) {
    tracing::info!(target: "audit", token = %who.name, change, world, version, "world changed");
}
