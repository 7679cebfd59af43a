//! The `serve` configuration file (TOML). Every key is optional; command-line flags override it.
//!
//! ```toml
//! addr = "127.0.0.1:50051"        # listen address; port 0 picks a free one
//! robots = "robots.toml"          # extra robots on top of the built-in catalogue
//! reflection = true               # serve gRPC reflection (v1 and v1alpha)
//!
//! [limits]
//! max_sessions = 64
//! max_obstacles_per_world = 1024
//! max_path_length = 100000        # waypoints of a PlanPath
//! max_batch_length = 100000       # ResolveBatch commands, ForwardKinematics configurations
//! max_path_samples = 36000000     # PlanPath waypoints × samples
//! max_path_transitions = 500000000
//! max_hull_points = 20000         # per convex_hull obstacle
//! max_mesh_triangles = 200000     # per tri_mesh obstacle
//! max_world_bytes = 536870912     # geometry of all worlds together (estimated)
//! max_message_bytes = 16777216
//! max_worlds = 1024
//! compute_threads = 0             # heavy requests' threads; 0: one per core
//! compute_queue = 16              # heavy requests waiting at most
//! compute_idle = true             # heavy requests get only idle CPU (false: nice 19)
//! max_connections = 1024
//!
//! [timeouts]                      # seconds
//! drain = 5.0                     # after SIGTERM, before what is left ends UNAVAILABLE
//! keepalive_interval = 10.0       # HTTP/2 PING after this long without a frame...
//! keepalive_timeout = 10.0        # ...and the connection closes without an answer
//! idle_connection = 60.0          # a connection with no call in flight this long closes
//! start_message = 5.0             # a Teleoperate stream must send `start` within this
//! session_default = 10.0          # a session's silence timeout when `start` gives none
//!
//! [resolver]                      # server defaults; requests may override them
//! safety_distance = 0.02          # metres
//! alpha_rate = 2.0                # rad/s
//!
//! [worlds]                        # named worlds loaded at start (world files, world frame)
//! cell = "cell.toml"
//!
//! [tokens.operator]                # a token, by name (logs and audit lines show the name only)
//! sha256 = "9f86d081884c7d65…"     # its SHA-256 in hex; or token_file = "op.token",
//!                                  # token_env = "OP_TOKEN", or token = "clear text"
//! robots = ["paper"]               # the robots it acts on ("*" = every robot)
//! permissions = ["use", "command"] # use, command, take_over, edit_world, admin
//!
//! [tokens]                         # short form: clear token = robots, with use, command,
//! "s3cret-admin" = ["*"]           # take_over and edit_world ("*": admin)
//!
//! [store]                         # where worlds are kept (durable; changes survive restarts)
//! dir = "data"                    # default: the platform's local data directory
//! # ephemeral = true              # memory only
//! # url = "redis://127.0.0.1:6379/0"  # a fleet's shared store: worlds and command leases
//! # lease_ttl = 2.0               # seconds a shared command lease lives without renewal
//!
//! [web]                           # the live view in a browser; none: off
//! addr = "127.0.0.1:8080"         # same tokens as gRPC, read-only (`use`)
//!
//! [tls]                           # both or neither; none: plaintext
//! cert = "server.pem"             # PEM certificate chain, leaf first
//! key = "server.key"              # PEM private key (PKCS#8, PKCS#1 or SEC1)
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{Limits, SESSION_TIMEOUT_RANGE, Timeouts};
use crate::access::token::{Credential, Credentials, Digest, is_token68};
use crate::access::{Permission, Permissions, Principal, Robots};

/// The parsed file; relative paths are resolved against the file's directory.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ServeFile {
    /// Listen address, `host:port`.
    pub addr: Option<String>,
    /// A robots TOML file (see `Catalogue::with_file`).
    pub robots: Option<PathBuf>,
    /// Limit overrides.
    #[serde(default)]
    pub limits: LimitsFile,
    /// Timing overrides.
    #[serde(default)]
    pub timeouts: TimeoutsFile,
    /// Resolver default overrides.
    #[serde(default)]
    pub resolver: ResolverFile,
    /// World name → world file.
    #[serde(default)]
    pub worlds: BTreeMap<String, PathBuf>,
    /// Serve gRPC reflection (default true).
    pub reflection: Option<bool>,
    /// Token name → its secret, robots and permissions (or, short form, clear token → robots).
    #[serde(default)]
    pub tokens: BTreeMap<String, toml::Value>,
    /// The file's directory, against which `token_file` paths resolve.
    #[serde(skip)]
    pub dir: PathBuf,
    /// TLS certificate and key files.
    #[serde(default)]
    pub tls: TlsFile,
    /// Where worlds are kept.
    #[serde(default)]
    pub store: StoreFile,
    /// The live view.
    #[serde(default)]
    pub web: WebFile,
}

/// `[web]`: the live view in a browser.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WebFile {
    /// Its listen address, `host:port` (port 0 picks a free one); none: no live view.
    pub addr: Option<String>,
}

/// `[store]`: the world store.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StoreFile {
    /// Its directory (relative to the file); default: the platform's local data directory.
    pub dir: Option<PathBuf>,
    /// `true`: worlds in memory only.
    pub ephemeral: Option<bool>,
    /// A shared store (`redis://…`) for a fleet of servers: worlds and command leases.
    pub url: Option<String>,
    /// Seconds a shared command lease lives without renewal (default 2; at least 0.2). Its
    /// holder renews it every quarter of that and stops commanding after three quarters
    /// without a renewal; a take-over completes within about a quarter.
    pub lease_ttl: Option<f64>,
}

/// `[tls]`: PEM files of the server's identity; both or neither.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TlsFile {
    /// PEM certificate chain, leaf first.
    pub cert: Option<PathBuf>,
    /// PEM private key.
    pub key: Option<PathBuf>,
}

impl TlsFile {
    /// The (certificate, key) pair, `None` for neither.
    ///
    /// # Errors
    /// A message naming the missing key when only one of the two is given; `cert_name` and
    /// `key_name` spell the keys as the caller does (e.g. `"[tls] key"` or `"--tls-key"`).
    pub fn pair(
        &self,
        cert_name: &str,
        key_name: &str,
    ) -> Result<Option<(PathBuf, PathBuf)>, String> {
        match (&self.cert, &self.key) {
            (Some(c), Some(k)) => Ok(Some((c.clone(), k.clone()))),
            (None, None) => Ok(None),
            (Some(_), None) => Err(format!(
                "{cert_name} is set but {key_name} is not: give both or neither"
            )),
            (None, Some(_)) => Err(format!(
                "{key_name} is set but {cert_name} is not: give both or neither"
            )),
        }
    }
}

/// `[tokens.NAME]`: one token in the long form.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenTable {
    token: Option<String>,
    sha256: Option<String>,
    token_file: Option<PathBuf>,
    token_env: Option<String>,
    robots: Vec<String>,
    permissions: Vec<String>,
}

impl TokenTable {
    /// The digest of the one secret given: a clear token, a digest, a file (its content without
    /// one final line break) or an environment variable (its exact value).
    fn digest(&self, dir: &Path, env: &impl Fn(&str) -> Option<String>) -> Result<Digest, String> {
        let clear = |t: &str, from: &str| {
            if is_token68(t) {
                Ok(Digest::of(t))
            } else {
                Err(format!(
                    "the token from {from} has characters outside A–Z a–z 0–9 - . _ ~ + / (then =)"
                ))
            }
        };
        match (&self.token, &self.sha256, &self.token_file, &self.token_env) {
            (Some(t), None, None, None) => clear(t, "`token`"),
            (None, Some(h), None, None) => Digest::from_hex(h).map_err(|e| format!("sha256: {e}")),
            (None, None, Some(f), None) => {
                let path = dir.join(f);
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| format!("token_file {}: {e}", path.display()))?;
                let t = text
                    .strip_suffix("\r\n")
                    .or_else(|| text.strip_suffix('\n'))
                    .unwrap_or(&text);
                clear(t, &format!("token_file {}", path.display()))
            }
            (None, None, None, Some(var)) => {
                let t = env(var).ok_or_else(|| format!("token_env: {var} is not set"))?;
                clear(&t, &format!("token_env {var}"))
            }
            _ => Err("give exactly one of token, sha256, token_file, token_env".into()),
        }
    }
}

/// `[limits]`: each key overrides one field of [`Limits`].
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LimitsFile {
    /// See [`Limits::max_sessions`].
    pub max_sessions: Option<usize>,
    /// See [`Limits::max_obstacles_per_world`].
    pub max_obstacles_per_world: Option<usize>,
    /// See [`Limits::max_path_length`].
    pub max_path_length: Option<usize>,
    /// See [`Limits::max_batch_length`].
    pub max_batch_length: Option<usize>,
    /// See [`Limits::max_path_samples`].
    pub max_path_samples: Option<usize>,
    /// See [`Limits::max_path_transitions`].
    pub max_path_transitions: Option<usize>,
    /// See [`Limits::max_hull_points`].
    pub max_hull_points: Option<usize>,
    /// See [`Limits::max_mesh_triangles`].
    pub max_mesh_triangles: Option<usize>,
    /// See [`Limits::max_world_bytes`].
    pub max_world_bytes: Option<usize>,
    /// See [`Limits::max_message_bytes`].
    pub max_message_bytes: Option<usize>,
    /// See [`Limits::max_worlds`].
    pub max_worlds: Option<usize>,
    /// See [`Limits::compute_threads`].
    pub compute_threads: Option<usize>,
    /// See [`Limits::compute_queue`].
    pub compute_queue: Option<usize>,
    /// See [`Limits::compute_idle`].
    pub compute_idle: Option<bool>,
    /// See [`Limits::max_connections`].
    pub max_connections: Option<usize>,
}

/// `[timeouts]`: each key (seconds) overrides one field of [`Timeouts`].
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TimeoutsFile {
    /// See [`Timeouts::drain`].
    pub drain: Option<f64>,
    /// See [`Timeouts::keepalive_interval`].
    pub keepalive_interval: Option<f64>,
    /// See [`Timeouts::keepalive_timeout`].
    pub keepalive_timeout: Option<f64>,
    /// See [`Timeouts::idle_connection`].
    pub idle_connection: Option<f64>,
    /// See [`Timeouts::start_message`].
    pub start_message: Option<f64>,
    /// See [`Timeouts::session_default`]; within [`SESSION_TIMEOUT_RANGE`].
    pub session_default: Option<f64>,
}

impl TimeoutsFile {
    /// `base` with this file's overrides.
    ///
    /// # Errors
    /// A message naming the key whose value is not a finite number of seconds > 0 (≥ 0 for
    /// `drain`), or a `session_default` outside [`SESSION_TIMEOUT_RANGE`].
    pub fn apply(&self, mut base: Timeouts) -> Result<Timeouts, String> {
        let set = |dst: &mut std::time::Duration, key: &str, v: Option<f64>, zero_ok: bool| {
            if let Some(v) = v {
                if !(v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0)) && v < 1e9) {
                    return Err(format!(
                        "[timeouts] {key} = {v}: must be a finite number of seconds {}",
                        if zero_ok { ">= 0" } else { "> 0" }
                    ));
                }
                *dst = std::time::Duration::from_secs_f64(v);
            }
            Ok(())
        };
        set(&mut base.drain, "drain", self.drain, true)?;
        set(
            &mut base.keepalive_interval,
            "keepalive_interval",
            self.keepalive_interval,
            false,
        )?;
        set(
            &mut base.keepalive_timeout,
            "keepalive_timeout",
            self.keepalive_timeout,
            false,
        )?;
        set(
            &mut base.idle_connection,
            "idle_connection",
            self.idle_connection,
            false,
        )?;
        set(
            &mut base.start_message,
            "start_message",
            self.start_message,
            false,
        )?;
        if let Some(v) = self.session_default {
            let (lo, hi) = SESSION_TIMEOUT_RANGE;
            if !(lo..=hi).contains(&v) {
                return Err(format!(
                    "[timeouts] session_default = {v}: must be in {lo}..={hi} s"
                ));
            }
            base.session_default = std::time::Duration::from_secs_f64(v);
        }
        Ok(base)
    }
}

/// `[resolver]`: server-wide resolver defaults.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ResolverFile {
    /// Metres, ≥ 0.
    pub safety_distance: Option<f64>,
    /// rad/s, > 0.
    pub alpha_rate: Option<f64>,
}

impl LimitsFile {
    /// `base` with this file's overrides.
    pub fn apply(&self, mut base: Limits) -> Limits {
        let set = |dst: &mut usize, v: Option<usize>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut base.max_sessions, self.max_sessions);
        set(
            &mut base.max_obstacles_per_world,
            self.max_obstacles_per_world,
        );
        set(&mut base.max_path_length, self.max_path_length);
        set(&mut base.max_message_bytes, self.max_message_bytes);
        set(&mut base.max_worlds, self.max_worlds);
        set(&mut base.max_batch_length, self.max_batch_length);
        set(&mut base.max_path_samples, self.max_path_samples);
        set(&mut base.max_path_transitions, self.max_path_transitions);
        set(&mut base.max_hull_points, self.max_hull_points);
        set(&mut base.max_mesh_triangles, self.max_mesh_triangles);
        set(&mut base.max_world_bytes, self.max_world_bytes);
        set(&mut base.compute_threads, self.compute_threads);
        set(&mut base.compute_queue, self.compute_queue);
        set(&mut base.max_connections, self.max_connections);
        if let Some(idle) = self.compute_idle {
            base.compute_idle = idle;
        }
        base
    }
}

impl ServeFile {
    /// The `[tokens]` table as credentials; `env` reads an environment variable (`token_env`).
    ///
    /// # Errors
    /// A message naming the `[tokens.NAME]` entry and what is wrong with it.
    pub fn credentials(&self, env: impl Fn(&str) -> Option<String>) -> Result<Credentials, String> {
        let mut entries = Vec::with_capacity(self.tokens.len());
        let mut unnamed = 0;
        for (key, value) in &self.tokens {
            let entry = match value {
                toml::Value::Array(_) => {
                    // The key is the secret itself: it must not reach a message or a log.
                    unnamed += 1;
                    let name = format!("unnamed-{unnamed}");
                    let robots: Vec<String> = value.clone().try_into().map_err(|_| {
                        format!("[tokens] {name}: the short form is \"token\" = [\"robot\", …]")
                    })?;
                    if !is_token68(key) {
                        return Err(format!(
                            "[tokens] {name}: a token is made of A–Z a–z 0–9 - . _ ~ + / (then =)"
                        ));
                    }
                    let permissions = if robots.iter().any(|r| r == "*") {
                        Permissions::of([Permission::Admin])
                    } else {
                        Permissions::of([
                            Permission::Use,
                            Permission::Command,
                            Permission::TakeOver,
                            Permission::EditWorld,
                        ])
                    };
                    let principal = Principal {
                        name,
                        robots: Robots::from_names(&robots),
                        permissions,
                    };
                    Credential::new(Digest::of(key), principal)
                }
                toml::Value::Table(_) => {
                    let at = |e: String| format!("[tokens.{key}]: {e}");
                    let t: TokenTable = value
                        .clone()
                        .try_into()
                        .map_err(|e: toml::de::Error| at(e.message().to_owned()))?;
                    let digest = t.digest(&self.dir, &env).map_err(at)?;
                    if t.robots.is_empty() {
                        return Err(at("`robots` is empty; name robots or \"*\"".into()));
                    }
                    let permissions = t
                        .permissions
                        .iter()
                        .map(|p| Permission::parse(p))
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(at)?;
                    let principal = Principal {
                        name: key.clone(),
                        robots: Robots::from_names(&t.robots),
                        permissions: Permissions::of(permissions),
                    };
                    Credential::new(digest, principal)
                }
                _ => {
                    return Err("[tokens]: each entry is a table [tokens.NAME] \
                                (or the short form \"token\" = [robots])"
                        .to_owned());
                }
            };
            entries.push(entry);
        }
        Credentials::new(entries).map_err(|e| format!("[tokens]: {e}"))
    }

    /// Reads and parses `path`, resolving relative paths against its directory.
    ///
    /// # Errors
    /// A message naming the file for an I/O or TOML error.
    pub fn load(path: &Path) -> Result<ServeFile, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut f: ServeFile =
            toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        f.dir = dir.to_owned();
        if let Some(r) = &mut f.robots {
            *r = dir.join(&*r);
        }
        for p in f.worlds.values_mut() {
            *p = dir.join(&*p);
        }
        for p in [&mut f.tls.cert, &mut f.tls.key, &mut f.store.dir]
            .into_iter()
            .flatten()
        {
            *p = dir.join(&*p);
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_and_unknown_keys() {
        let f: ServeFile =
            toml::from_str("addr = \"127.0.0.1:0\"\n[limits]\nmax_sessions = 3\n").unwrap();
        assert_eq!(f.limits.apply(Limits::default()).max_sessions, 3);
        assert!(toml::from_str::<ServeFile>("adress = \"x\"").is_err());
        let t: ServeFile =
            toml::from_str("[timeouts]\ndrain = 0.5\nsession_default = 0.05\n").unwrap();
        let t = t.timeouts.apply(Timeouts::default()).unwrap();
        assert_eq!(t.drain, std::time::Duration::from_millis(500));
        assert_eq!(t.session_default, std::time::Duration::from_millis(50));
        let bad: ServeFile = toml::from_str("[timeouts]\nsession_default = 120.0\n").unwrap();
        let e = bad.timeouts.apply(Timeouts::default()).unwrap_err();
        assert!(e.contains("session_default"), "{e}");
        let bad: ServeFile = toml::from_str("[timeouts]\nstart_message = -1.0\n").unwrap();
        assert!(bad.timeouts.apply(Timeouts::default()).is_err());
    }

    /// `compute_idle` reaches the limits, defaults to true, and is a boolean.
    #[test]
    fn compute_idle_is_read_and_defaults_to_idle() {
        assert!(Limits::default().compute_idle);
        let f: ServeFile = toml::from_str("[limits]\ncompute_idle = false\n").unwrap();
        assert!(!f.limits.apply(Limits::default()).compute_idle);
        let f: ServeFile = toml::from_str("[limits]\ncompute_queue = 2\n").unwrap();
        assert!(f.limits.apply(Limits::default()).compute_idle);
        assert!(toml::from_str::<ServeFile>("[limits]\ncompute_idle = 1\n").is_err());
    }

    /// The example at the top of this module is a valid configuration file.
    #[test]
    fn the_documented_example_parses() {
        let doc: String = include_str!("config.rs")
            .lines()
            .take_while(|l| l.starts_with("//!"))
            .map(|l| l.trim_start_matches("//!").strip_prefix(' ').unwrap_or(""))
            .collect::<Vec<_>>()
            .join("\n");
        let start = doc.find("```toml").expect("a TOML example") + "```toml".len();
        let end = start + doc[start..].find("```").expect("its end");
        let f: ServeFile = toml::from_str(&doc[start..end]).unwrap();
        // Keys land in the tables they are meant for (a key after a table header belongs to it).
        assert_eq!(f.reflection, Some(true));
        assert_eq!(f.limits.apply(Limits::default()).max_sessions, 64);
        assert_eq!(f.worlds.len(), 1);
        // And the README's `serve.toml`, every key of it.
        let readme = include_str!("../../README.md");
        let at = readme
            .find("`serve.toml` (every key optional")
            .expect("the README's serve.toml");
        let start = at + readme[at..].find("```toml").expect("its block") + "```toml".len();
        let end = start + readme[start..].find("```").expect("its end");
        let f: ServeFile = toml::from_str(&readme[start..end]).unwrap();
        assert!(f.limits.apply(Limits::default()).compute_idle);
    }

    #[test]
    fn tls_paths_are_relative_to_the_file_and_come_in_pairs() {
        let dir = std::env::temp_dir().join(format!("elbowroom-tls-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("serve.toml");
        std::fs::write(
            &path,
            "[tls]\ncert = \"server.pem\"\nkey = \"server.key\"\n",
        )
        .unwrap();
        let f = ServeFile::load(&path).unwrap();
        let (c, k) = f.tls.pair("[tls] cert", "[tls] key").unwrap().unwrap();
        assert_eq!((c, k), (dir.join("server.pem"), dir.join("server.key")));
        std::fs::remove_dir_all(&dir).unwrap();

        let only_cert: ServeFile = toml::from_str("[tls]\ncert = \"a.pem\"\n").unwrap();
        let e = only_cert.tls.pair("[tls] cert", "[tls] key").unwrap_err();
        assert!(e.contains("[tls] key"), "{e}");
        let only_key = TlsFile {
            cert: None,
            key: Some("k".into()),
        };
        let e = only_key.pair("--tls-cert", "--tls-key").unwrap_err();
        assert!(e.contains("--tls-cert"), "{e}");
        assert_eq!(TlsFile::default().pair("a", "b").unwrap(), None);
        assert!(toml::from_str::<ServeFile>("[tls]\ncrt = \"x\"").is_err());
    }
}
