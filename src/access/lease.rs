//! Command leases: at most one session at a time commands a robot that stands for one physical
//! arm.
//!
//! A lease is taken when a session starts and released when its [`Lease`] is dropped (the
//! session ended for whatever reason: stream closed, heartbeat lapsed, server stopping). A
//! session allowed to take over ends the holder's lease: the holder's [`Lease::revoked`]
//! completes with who took it, and the holder ends its stream.
//!
//! [`LeaseStore`] is the seam for a store shared by several servers; [`LocalLeases`] keeps the
//! leases of one process, [`super::shared_lease::SharedLeases`] those of a fleet. A shared
//! lease can also be lost (it expired because its server could not renew it): the holder then
//! hears [`Revoked::Lost`] before the store could give the robot to anyone else.

use std::collections::HashMap;
use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::watch;

/// Who holds a lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// The server's session id.
    pub session: u64,
    /// The name of the holder's token.
    pub principal: String,
    /// When the lease was taken.
    pub since: Instant,
}

impl fmt::Display for Holder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "session {} (token {:?}) for {:.3} s",
            self.session,
            self.principal,
            self.since.elapsed().as_secs_f64()
        )
    }
}

/// The lease is held by another session and take-over was not asked for.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot {robot:?} is commanded by {holder}; ask for take_over to end that session")]
pub struct Held {
    /// The robot.
    pub robot: String,
    /// Its current holder.
    pub holder: Holder,
}

/// Why a lease could not be taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AcquireError {
    /// Another session holds it.
    #[error(transparent)]
    Held(#[from] Held),
    /// The lease store cannot be reached, or a take-over did not complete in time.
    #[error("command lease of robot {robot:?}: {reason}")]
    Unavailable {
        /// The robot.
        robot: String,
        /// What went wrong.
        reason: String,
    },
}

/// Why a held lease ended without its holder letting it go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Revoked {
    /// Another session took it over.
    TakenOver(Holder),
    /// It could not be kept (its server could not renew it in the shared store in time), so
    /// another server may now give it away: the holder must stop commanding.
    Lost(String),
}

impl fmt::Display for Revoked {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Revoked::TakenOver(by) => write!(f, "was taken over by {by}"),
            Revoked::Lost(why) => write!(f, "was lost ({why})"),
        }
    }
}

/// Where leases live.
pub trait LeaseStore: Send + Sync + fmt::Debug {
    /// Takes the command lease of `robot` for `holder`; with `take_over`, ends the current
    /// holder's lease first. May block (a shared store waits for the holder to let go).
    ///
    /// # Errors
    /// [`AcquireError::Held`] when another session holds it and `take_over` is false;
    /// [`AcquireError::Unavailable`] when the store cannot answer.
    fn acquire(&self, robot: &str, holder: Holder, take_over: bool) -> Result<Lease, AcquireError>;

    /// The holder of `robot`'s lease, if any.
    fn holder(&self, robot: &str) -> Option<Holder>;
}

/// A held lease; dropping it releases it (unless it was taken over).
pub struct Lease {
    robot: String,
    holder: Holder,
    revoked: watch::Receiver<Option<Revoked>>,
    /// Until when the lease is surely ours (a shared lease: moved on by each renewal).
    valid_until: Option<watch::Receiver<Instant>>,
    release: Option<Box<dyn FnOnce() + Send + Sync>>,
}

impl fmt::Debug for Lease {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Lease")
            .field("robot", &self.robot)
            .field("holder", &self.holder)
            .finish_non_exhaustive()
    }
}

impl Lease {
    /// A lease whose revocation arrives on `revoked` and whose release runs `release`; for
    /// [`LeaseStore`] implementations.
    pub fn new(
        robot: &str,
        holder: Holder,
        revoked: watch::Receiver<Option<Revoked>>,
        release: Box<dyn FnOnce() + Send + Sync>,
    ) -> Self {
        Lease {
            robot: robot.to_owned(),
            holder,
            revoked,
            valid_until: None,
            release: Some(release),
        }
    }

    /// A lease that is lost unless `valid_until` keeps moving into the future (renewals of a
    /// shared lease): [`Lease::revoked`] completes with [`Revoked::Lost`] once it has passed.
    pub fn expiring(mut self, valid_until: watch::Receiver<Instant>) -> Self {
        self.valid_until = Some(valid_until);
        self
    }

    /// The robot.
    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// This lease's holder.
    pub fn holder(&self) -> &Holder {
        &self.holder
    }

    /// Completes when another session takes the lease over, or when it is lost; never
    /// completes otherwise.
    pub async fn revoked(&mut self) -> Revoked {
        let lost = || Revoked::Lost("it could not be renewed in the shared store in time".into());
        let Lease {
            revoked,
            valid_until,
            ..
        } = self;
        let mut renewer_alive = valid_until.is_some();
        loop {
            let until = valid_until.as_ref().map(|v| *v.borrow());
            let renewed = async {
                match valid_until.as_mut() {
                    Some(v) if renewer_alive => v.changed().await.is_ok(),
                    _ => std::future::pending().await,
                }
            };
            // What woke us: `Some(Some(r))` a revocation, `Some(None)` the store dropped its
            // side (the lease stays ours until its deadline, if it has one), `None` a renewal.
            let woke: Option<Option<Revoked>> = tokio::select! {
                biased;
                // The guard the wait returns must not live across an await.
                r = revoked.wait_for(Option::is_some) => Some(r.ok().and_then(|g| g.clone())),
                () = async {
                    match until {
                        Some(t) => tokio::time::sleep_until(t.into()).await,
                        None => std::future::pending().await,
                    }
                } => return lost(),
                alive = renewed => {
                    renewer_alive = alive;
                    None
                }
            };
            match woke {
                Some(Some(by)) => return by,
                Some(None) => match until {
                    Some(t) => {
                        tokio::time::sleep_until(t.into()).await;
                        return lost();
                    }
                    None => std::future::pending::<()>().await,
                },
                None => {}
            }
        }
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        if let Some(release) = self.release.take() {
            release();
        }
    }
}

#[derive(Debug)]
struct Entry {
    holder: Holder,
    revoke: watch::Sender<Option<Revoked>>,
}

/// The leases of this process.
#[derive(Debug, Default, Clone)]
pub struct LocalLeases {
    held: Arc<Mutex<HashMap<String, Entry>>>,
}

impl LeaseStore for LocalLeases {
    fn acquire(&self, robot: &str, holder: Holder, take_over: bool) -> Result<Lease, AcquireError> {
        let mut held = self.held.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(current) = held.get(robot) {
            if !take_over {
                return Err(Held {
                    robot: robot.to_owned(),
                    holder: current.holder.clone(),
                }
                .into());
            }
            current
                .revoke
                .send_replace(Some(Revoked::TakenOver(holder.clone())));
        }
        let (revoke, revoked) = watch::channel(None);
        held.insert(
            robot.to_owned(),
            Entry {
                holder: holder.clone(),
                revoke,
            },
        );
        let map = self.held.clone();
        let (name, session) = (robot.to_owned(), holder.session);
        let release = Box::new(move || {
            let mut held = map.lock().unwrap_or_else(|p| p.into_inner());
            // A lease taken over belongs to its new holder now: leave it.
            if held.get(&name).is_some_and(|e| e.holder.session == session) {
                held.remove(&name);
            }
        });
        Ok(Lease::new(robot, holder, revoked, release))
    }

    fn holder(&self, robot: &str) -> Option<Holder> {
        self.held
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(robot)
            .map(|e| e.holder.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn holder(session: u64) -> Holder {
        Holder {
            session,
            principal: format!("t{session}"),
            since: Instant::now(),
        }
    }

    #[tokio::test]
    async fn one_holder_at_a_time_released_on_drop_and_taken_over_on_request() {
        let store = LocalLeases::default();
        let mut first = store.acquire("iiwa14", holder(1), false).unwrap();
        let Err(AcquireError::Held(e)) = store.acquire("iiwa14", holder(2), false) else {
            panic!("held");
        };
        assert_eq!(e.holder.session, 1);
        assert!(e.to_string().contains("session 1 (token \"t1\")"), "{e}");
        // Another robot is independent.
        let other = store.acquire("paper", holder(3), false).unwrap();
        assert_eq!(store.holder("paper").unwrap().session, 3);
        drop(other);
        assert_eq!(store.holder("paper"), None);
        // Take-over: the first holder hears who took it; its drop leaves the new lease alone.
        let second = store.acquire("iiwa14", holder(4), true).unwrap();
        let by = tokio::time::timeout(Duration::from_secs(5), first.revoked())
            .await
            .expect("the first holder is told at once");
        assert!(matches!(by, Revoked::TakenOver(h) if h.session == 4));
        drop(first);
        assert_eq!(store.holder("iiwa14").unwrap().session, 4);
        assert!(store.acquire("iiwa14", holder(5), false).is_err());
        drop(second);
        assert_eq!(store.holder("iiwa14"), None);
        let mut third = store.acquire("iiwa14", holder(6), false).unwrap();
        assert_eq!(third.holder().session, 6);
        assert_eq!(third.robot(), "iiwa14");
        let never = tokio::time::timeout(Duration::from_millis(20), third.revoked()).await;
        assert!(never.is_err(), "a lease nobody took over is not revoked");
    }
}
