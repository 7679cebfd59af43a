//! Who may do what: bearer tokens ([`token`]), the permissions they carry on robots, the robots a
//! world belongs to, and command leases ([`lease`]) that give one session at a time the right to
//! command a physical arm.
//!
//! The rule that joins them, in one place so that every door (each RPC and the stream) applies
//! the same one:
//! - a call on a robot needs a permission on that robot ([`Principal::check`]);
//! - a world may be read by a token that may `use` any of its robots, and changed or deleted by a
//!   token that holds `edit_world` on every one of them ([`Principal::check_world`]); a world
//!   that names no robots belongs to every robot;
//! - `admin` holds every permission on every robot and world.
//!
//! This module knows nothing of gRPC: the service maps a [`Denied`] onto PERMISSION_DENIED.

pub mod lease;
pub mod shared_lease;
pub mod token;

use std::collections::BTreeSet;
use std::fmt;

/// One thing a token may do with the robots it names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Permission {
    /// Read: robot descriptions, kinematics, stateless resolution and path planning, and the
    /// worlds of the robot.
    Use,
    /// Open a teleoperation session on the robot (taking its command lease when the robot is
    /// exclusive).
    Command,
    /// Take over the command lease of a robot that another session holds.
    TakeOver,
    /// Create, change and delete worlds whose robots are all ones the token names.
    EditWorld,
    /// Everything, on every robot and every world (including worlds that name no robots).
    Admin,
}

impl Permission {
    /// Every permission, in the order of their bits.
    pub const ALL: [Permission; 5] = [
        Permission::Use,
        Permission::Command,
        Permission::TakeOver,
        Permission::EditWorld,
        Permission::Admin,
    ];

    /// The name used in configuration files and messages.
    pub fn name(self) -> &'static str {
        match self {
            Permission::Use => "use",
            Permission::Command => "command",
            Permission::TakeOver => "take_over",
            Permission::EditWorld => "edit_world",
            Permission::Admin => "admin",
        }
    }

    /// The permission called `name`.
    ///
    /// # Errors
    /// A message listing the valid names.
    pub fn parse(name: &str) -> Result<Self, String> {
        Permission::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| {
                let names: Vec<_> = Permission::ALL.iter().map(|p| p.name()).collect();
                format!("unknown permission {name:?}; one of {}", names.join(", "))
            })
    }

    fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

impl fmt::Display for Permission {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A set of [`Permission`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Permissions(u8);

impl Permissions {
    /// Every permission (`admin` included).
    pub const EVERYTHING: Permissions = Permissions(0b1_1111);

    /// The set holding `ps`.
    pub fn of(ps: impl IntoIterator<Item = Permission>) -> Self {
        Permissions(ps.into_iter().fold(0, |b, p| b | p.bit()))
    }

    /// Whether `p` is granted; `admin` grants everything.
    pub fn allows(self, p: Permission) -> bool {
        self.0 & (p.bit() | Permission::Admin.bit()) != 0
    }

    /// The permissions held, in [`Permission::ALL`] order.
    pub fn iter(self) -> impl Iterator<Item = Permission> {
        Permission::ALL
            .into_iter()
            .filter(move |p| self.0 & p.bit() != 0)
    }
}

/// A set of robots: every robot, or these names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Robots {
    /// Every robot (`"*"` in configuration).
    All,
    /// These robots.
    Named(BTreeSet<String>),
}

impl Robots {
    /// The set named by `names`, where `"*"` stands for every robot.
    pub fn from_names<S: AsRef<str>>(names: impl IntoIterator<Item = S>) -> Self {
        let mut set = BTreeSet::new();
        for n in names {
            if n.as_ref() == "*" {
                return Robots::All;
            }
            set.insert(n.as_ref().to_owned());
        }
        Robots::Named(set)
    }

    /// Whether `robot` is in the set.
    pub fn contains(&self, robot: &str) -> bool {
        match self {
            Robots::All => true,
            Robots::Named(s) => s.contains(robot),
        }
    }
}

/// The robots a world belongs to: those of a cell, or one robot's private world. Empty means
/// every robot (a world declared without robots).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct WorldScope {
    robots: BTreeSet<String>,
}

impl WorldScope {
    /// The scope of a world declared for `robots` (none: every robot).
    pub fn new<S: Into<String>>(robots: impl IntoIterator<Item = S>) -> Self {
        WorldScope {
            robots: robots.into_iter().map(Into::into).collect(),
        }
    }

    /// Whether the world names no robots and so belongs to every one.
    pub fn is_everyone(&self) -> bool {
        self.robots.is_empty()
    }

    /// The robots named, sorted (empty for every robot).
    pub fn robots(&self) -> impl ExactSizeIterator<Item = &str> {
        self.robots.iter().map(String::as_str)
    }

    /// Whether a session or call for `robot` may use the world.
    pub fn admits(&self, robot: &str) -> bool {
        self.robots.is_empty() || self.robots.contains(robot)
    }
}

/// What a call wants to do with a world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldAccess {
    /// Read it or resolve against it.
    Read,
    /// Create, change or delete it.
    Edit,
}

/// An authenticated caller: its name (for logs and audit lines, never the secret), the robots it
/// may act on and what it may do with them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's name from the configuration; `"anonymous"` when authentication is off.
    pub name: String,
    /// The robots the permissions apply to.
    pub robots: Robots,
    /// What the token may do.
    pub permissions: Permissions,
}

/// A refusal: who lacked which permission on which robot (and for which world).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("token {principal:?} lacks `{permission}` on robot {robot:?}{}", world_suffix(.world))]
pub struct Denied {
    /// The caller's name.
    pub principal: String,
    /// What it lacked.
    pub permission: Permission,
    /// The robot it lacked it on (`"*"` for a world that belongs to every robot).
    pub robot: String,
    /// The world asked for, if any.
    pub world: Option<String>,
}

fn world_suffix(w: &Option<String>) -> String {
    w.as_ref()
        .map(|w| format!(" (world {w:?})"))
        .unwrap_or_default()
}

impl Principal {
    /// The caller when no tokens are configured: everything is allowed.
    pub fn anonymous() -> Self {
        Principal {
            name: "anonymous".into(),
            robots: Robots::All,
            permissions: Permissions::EVERYTHING,
        }
    }

    /// Whether the caller holds `permission` on `robot`.
    pub fn may(&self, permission: Permission, robot: &str) -> bool {
        self.permissions.allows(Permission::Admin)
            || (self.permissions.allows(permission) && self.robots.contains(robot))
    }

    /// [`Principal::may`] as a result.
    ///
    /// # Errors
    /// [`Denied`] naming `robot`.
    pub fn check(&self, permission: Permission, robot: &str) -> Result<(), Denied> {
        if self.may(permission, robot) {
            Ok(())
        } else {
            Err(self.denied(permission, robot, None))
        }
    }

    /// Whether the caller may read (`use` on any of its robots) or edit (`edit_world` on every
    /// one of them) a world of `scope`.
    ///
    /// # Errors
    /// [`Denied`] naming a robot the caller lacks: for an edit, the first (sorted) robot of the
    /// scope it lacks; for a read, the first robot of the scope. A world that belongs to every
    /// robot is edited only by a token for every robot (`"*"`), and read by any token with `use`.
    pub fn check_world(
        &self,
        access: WorldAccess,
        world: &str,
        scope: &WorldScope,
    ) -> Result<(), Denied> {
        if self.permissions.allows(Permission::Admin) {
            return Ok(());
        }
        let deny = |p: Permission, robot: &str| Err(self.denied(p, robot, Some(world)));
        match access {
            WorldAccess::Read => {
                if !self.permissions.allows(Permission::Use) {
                    return deny(Permission::Use, scope.robots().next().unwrap_or("*"));
                }
                if scope.is_everyone() || scope.robots().any(|r| self.robots.contains(r)) {
                    Ok(())
                } else {
                    deny(Permission::Use, scope.robots().next().unwrap_or("*"))
                }
            }
            WorldAccess::Edit => {
                let p = Permission::EditWorld;
                if scope.is_everyone() {
                    if self.permissions.allows(p) && self.robots == Robots::All {
                        return Ok(());
                    }
                    return deny(p, "*");
                }
                match scope
                    .robots()
                    .find(|r| !(self.permissions.allows(p) && self.robots.contains(r)))
                {
                    Some(r) => deny(p, r),
                    None => Ok(()),
                }
            }
        }
    }

    /// The robots of `all` the caller may `use`, for listings.
    pub fn visible<'a, I: IntoIterator<Item = &'a str>>(
        &self,
        all: I,
    ) -> impl Iterator<Item = &'a str> + use<'a, '_, I> {
        all.into_iter().filter(|r| self.may(Permission::Use, r))
    }

    fn denied(&self, permission: Permission, robot: &str, world: Option<&str>) -> Denied {
        Denied {
            principal: self.name.clone(),
            permission,
            robot: robot.to_owned(),
            world: world.map(str::to_owned),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token(robots: &[&str], ps: &[Permission]) -> Principal {
        Principal {
            name: "t".into(),
            robots: Robots::from_names(robots.iter().copied()),
            permissions: Permissions::of(ps.iter().copied()),
        }
    }

    #[test]
    fn permission_names_round_trip_and_unknown_ones_are_listed() {
        for p in Permission::ALL {
            assert_eq!(Permission::parse(p.name()), Ok(p));
        }
        let e = Permission::parse("write").unwrap_err();
        assert!(e.contains("edit_world") && e.contains("\"write\""), "{e}");
    }

    #[test]
    fn admin_allows_everything_and_nothing_else_implies_another() {
        let admin = Permissions::of([Permission::Admin]);
        for p in Permission::ALL {
            assert!(admin.allows(p));
        }
        for p in Permission::ALL {
            let only = Permissions::of([p]);
            for q in Permission::ALL {
                assert_eq!(
                    only.allows(q),
                    p == q || p == Permission::Admin,
                    "{p} allows {q}?"
                );
            }
        }
        let set = Permissions::of([Permission::Use, Permission::EditWorld]);
        assert_eq!(
            set.iter().collect::<Vec<_>>(),
            [Permission::Use, Permission::EditWorld]
        );
    }

    #[test]
    fn a_robot_scoped_token_reads_shared_worlds_but_edits_only_its_own() {
        use Permission::*;
        let op = token(&["paper"], &[Use, Command, EditWorld]);
        let cell = WorldScope::new(["iiwa14", "paper"]);
        let private = WorldScope::new(["paper"]);
        let theirs = WorldScope::new(["iiwa14"]);
        let everyone = WorldScope::default();
        assert!(op.check_world(WorldAccess::Read, "cell", &cell).is_ok());
        let e = op
            .check_world(WorldAccess::Edit, "cell", &cell)
            .unwrap_err();
        assert_eq!((e.permission, e.robot.as_str()), (EditWorld, "iiwa14"));
        assert!(e.to_string().contains("\"cell\""), "{e}");
        assert!(op.check_world(WorldAccess::Edit, "mine", &private).is_ok());
        let e = op
            .check_world(WorldAccess::Read, "theirs", &theirs)
            .unwrap_err();
        assert_eq!((e.permission, e.robot.as_str()), (Use, "iiwa14"));
        assert!(op.check_world(WorldAccess::Read, "all", &everyone).is_ok());
        let e = op
            .check_world(WorldAccess::Edit, "all", &everyone)
            .unwrap_err();
        assert_eq!(e.robot, "*");
        // `*` robots with edit_world edit a world of every robot; a read-only token edits none.
        let all = token(&["*"], &[Use, EditWorld]);
        assert!(all.check_world(WorldAccess::Edit, "all", &everyone).is_ok());
        assert!(all.check_world(WorldAccess::Edit, "cell", &cell).is_ok());
        let reader = token(&["*"], &[Use]);
        let e = reader
            .check_world(WorldAccess::Edit, "cell", &cell)
            .unwrap_err();
        assert_eq!((e.permission, e.robot.as_str()), (EditWorld, "iiwa14"));
        let admin = token(&[], &[Admin]);
        for s in [&cell, &private, &theirs, &everyone] {
            assert!(admin.check_world(WorldAccess::Edit, "w", s).is_ok());
        }
    }

    #[test]
    fn robot_permissions_need_both_the_robot_and_the_permission() {
        use Permission::*;
        let op = token(&["paper"], &[Use]);
        assert!(op.check(Use, "paper").is_ok());
        let e = op.check(Command, "paper").unwrap_err();
        assert_eq!((e.permission, e.robot.as_str()), (Command, "paper"));
        assert_eq!(op.check(Use, "iiwa14").unwrap_err().robot, "iiwa14");
        assert_eq!(
            op.visible(["paper", "iiwa7", "iiwa14"]).collect::<Vec<_>>(),
            ["paper"]
        );
        assert!(Principal::anonymous().check(TakeOver, "anything").is_ok());
    }

    #[test]
    fn world_scopes_admit_their_robots_or_everyone() {
        assert!(WorldScope::default().admits("x"));
        let s = WorldScope::new(["b", "a", "b"]);
        assert_eq!(s.robots().collect::<Vec<_>>(), ["a", "b"]);
        assert!(s.admits("a") && !s.admits("c"));
    }
}
