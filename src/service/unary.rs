//! The unary handlers: Robots, Kinematics, Redundancy, Worlds.

use std::sync::Arc;

use tonic::{Request, Response, Status};

use super::State;
use super::convert as cv;
use super::error::Error;
use super::pb;
use crate::access::{Permission, Principal, WorldAccess, WorldScope};
use crate::kinematics::{
    Branch, IkTarget, augmented_jacobian, base_from_tool, condition_number, elbow_angle,
    forward_kinematics,
};
use crate::math::{Pose, Real};
use crate::redundancy::{
    ArcSet, Command, PathSettings, PlaneArcs, Resolver, joint_limit_arcs, plan_path,
    plane_safe_arcs,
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
        let m = self.0.robot(&r.robot)?;
        let limits = &self.0.config.limits;
        self.0.check_limit(
            "path length",
            limits.max_path_length,
            r.configurations.len(),
        )?;
        let results = r
            .configurations
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let q = cv::joints(&format!("configurations[{i}].q"), m, &c.q)?;
                Ok(pb::FkResult {
                    base_from_flange: Some(cv::pose_out(&forward_kinematics(m, &q))),
                    base_from_tool: Some(cv::pose_out(&base_from_tool(m, &q))),
                    alpha: elbow_angle(m, &q),
                    branch: u32::from(Branch::of(&q).index()),
                })
            })
            .collect::<Result<Vec<_>, Error>>()?;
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
        let (m, world, settings) = setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        self.0.check_limit(
            "path length",
            self.0.config.limits.max_path_length,
            r.commands.len(),
        )?;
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
        for c in &commands {
            let s = resolver
                .step(&world, c)
                .map_err(|e| Error::Internal(e.to_string()))?;
            solutions.push(cv::solution_out(m, &s));
        }
        Ok(Response::new(pb::ResolveBatchResponse {
            solutions,
            state: resolver.state().map(|s| cv::state_out(m, s)),
        }))
    }

    async fn plan_path(
        &self,
        request: Request<pb::PlanPathRequest>,
    ) -> Result<Response<pb::PlanPathResponse>, Status> {
        let r = request.get_ref();
        let who = self
            .0
            .authorize(request.metadata(), Permission::Use, &r.robot)?;
        let (m, world, settings) = setup(&self.0, &who, &r.robot, &r.world, r.options.as_ref())?;
        self.0.check_limit(
            "path length",
            self.0.config.limits.max_path_length,
            r.waypoints.len(),
        )?;
        let commands = r
            .waypoints
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let p = cv::pose(
                    &format!("waypoints[{i}].base_from_flange"),
                    w.base_from_flange.as_ref(),
                )?;
                let dt = if i == 0 {
                    w.dt
                } else {
                    positive_dt(&format!("waypoints[{i}].dt"), w.dt)?
                };
                Ok((p, dt))
            })
            .collect::<Result<Vec<(Pose, Real)>, Error>>()?;
        let start = if r.start.is_empty() {
            None
        } else {
            Some(cv::joints("start", m, &r.start)?)
        };
        let mut path = PathSettings::default();
        if r.samples != 0 {
            if !(8..=65536).contains(&r.samples) {
                return Err(Error::invalid(
                    "samples",
                    format!("must be 0 (default) or in 8..=65536, got {}", r.samples),
                )
                .into());
            }
            path.samples = r.samples as usize;
        }
        let plan = plan_path(m, &world, &commands, &settings, &path, start.as_ref())
            .map_err(|e| Error::invalid("waypoints", e.to_string()))?;
        Ok(Response::new(pb::PlanPathResponse {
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
        }))
    }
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

/// Applies an update message to `world` through the one [`WorldEdit`](crate::world::WorldEdit)
/// every door uses; the obstacle count is checked against `max_obstacles` first, and on any
/// error the world is unchanged.
pub(crate) fn apply_update(
    world: &mut World,
    u: &pb::UpdateWorldRequest,
    max_obstacles: usize,
    prefix: &str,
) -> Result<(), Error> {
    let edit = cv::world_edit(prefix, u)?;
    let total = edit.obstacle_count_after(world);
    if total > max_obstacles {
        return Err(Error::ResourceExhausted {
            limit: "obstacles per world",
            max: max_obstacles,
            requested: total,
        });
    }
    edit.apply(world).map_err(|e| cv::edit_error(prefix, e))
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
        let r = request.into_inner();
        if r.world.is_empty() {
            return Err(Error::invalid("world", "must be a non-empty name").into());
        }
        let scope = world_scope(&self.0, &r.robots)?;
        let update = pb::UpdateWorldRequest {
            world: r.world.clone(),
            add_obstacles: r.obstacles,
            replace_planes: true,
            planes: r.planes,
            clear_obstacles: true,
        };
        let max = self.0.config.limits.max_obstacles_per_world;
        let w = self.0.worlds.put(
            &r.world,
            scope,
            self.0.world_check(&who, WorldAccess::Edit, &r.world),
            || {
                let mut w = World::new();
                apply_update(&mut w, &update, max, "")?;
                Ok(w)
            },
        )?;
        let entry = self.0.worlds.get(&r.world)?;
        audit_world(&who, "put", &r.world, w.version());
        Ok(Response::new(world_info(&r.world, &w, &entry.scope())))
    }

    async fn update_world(
        &self,
        request: Request<pb::UpdateWorldRequest>,
    ) -> Result<Response<pb::WorldInfo>, Status> {
        let who = self.0.principal(request.metadata())?;
        let r = request.get_ref();
        let max = self.0.config.limits.max_obstacles_per_world;
        let entry = self.0.worlds.get(&r.world)?;
        let ((), w) = self.0.worlds.update_entry(
            &entry,
            &r.world,
            self.0.world_check(&who, WorldAccess::Edit, &r.world),
            |w| apply_update(w, r, max, ""),
        )?;
        audit_world(&who, "update", &r.world, w.version());
        Ok(Response::new(world_info(&r.world, &w, &entry.scope())))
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
        Ok(Response::new(pb::DeleteWorldResponse {}))
    }

    async fn get_world(
        &self,
        request: Request<pb::GetWorldRequest>,
    ) -> Result<Response<pb::WorldInfo>, Status> {
        let who = self.0.principal(request.metadata())?;
        let r = request.get_ref();
        let entry = self.0.worlds.get(&r.world)?;
        let scope = entry.scope();
        self.0.world_check(&who, WorldAccess::Read, &r.world)(&scope)?;
        let w = entry.load();
        let mut info = world_info(&r.world, &w, &scope);
        if r.include_geometry {
            info.geometry = Some(cv::geometry_out(&w));
        }
        Ok(Response::new(info))
    }
}

/// A world's declared robots: each must be in the catalogue. Empty: `None` (keep an existing
/// world's scope; a new world belongs to every robot).
fn world_scope(state: &State, robots: &[String]) -> Result<Option<WorldScope>, Error> {
    for (i, r) in robots.iter().enumerate() {
        state.robot(r).map_err(|_| {
            Error::invalid(
                format!("robots[{i}]"),
                format!("unknown robot {:?}", cv::shorten(r)),
            )
        })?;
    }
    Ok((!robots.is_empty()).then(|| WorldScope::new(robots.iter().cloned())))
}

/// The audit line of a world change.
pub(crate) fn audit_world(who: &Principal, change: &str, world: &str, version: u64) {
    tracing::info!(target: "audit", token = %who.name, change, world, version, "world changed");
}
