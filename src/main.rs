//! The `elbowroom` command line. Thin: parse arguments, load the catalogue, dispatch.

use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use elbowroom::cli;
use elbowroom::demo::run_paper_demo;
use elbowroom::kinematics::Branch;
use elbowroom::redundancy::{PathSettings, ResolverSettings};
use elbowroom::robot::Catalogue;
use elbowroom::world::{World, load_world, load_world_file};

#[derive(Parser)]
#[command(
    name = "elbowroom",
    version,
    about = "Online redundancy resolution for 7-DOF SRS arms"
)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct RobotArgs {
    /// Robot name from the catalogue (`elbowroom robots` lists them).
    #[arg(long)]
    robot: String,
    /// TOML file of extra robots.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// List the robot catalogue with each robot's parameters.
    Robots {
        /// TOML file of extra robots.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Forward kinematics: CSV rows of q1..q7 (rad) on stdin → pose and elbow angle on stdout.
    Fk {
        #[command(flatten)]
        robot: RobotArgs,
    },
    /// Inverse kinematics: CSV rows of T11..T44,alpha on stdin → one row per branch on stdout.
    Ik {
        #[command(flatten)]
        robot: RobotArgs,
        /// Only this branch: GC = 4·[q2<0] + 2·[q4<0] + [q6<0], 0..7.
        #[arg(long, value_parser = clap::value_parser!(u8).range(0..8))]
        branch: Option<u8>,
    },
    /// Online resolution, row by row with state: CSV rows T11..T44[,dt] → row,outcome,branch,
    /// alpha,q1..q7,min_clearance,position_error,orientation_error,binding.
    Resolve {
        #[command(flatten)]
        robot: RobotArgs,
        #[command(flatten)]
        resolve: ResolveArgs,
    },
    /// One plan over the whole path (same input and output as `resolve`).
    Path {
        #[command(flatten)]
        robot: RobotArgs,
        #[command(flatten)]
        resolve: ResolveArgs,
        /// Elbow-angle samples per waypoint for the corridor search.
        #[arg(long, default_value_t = 360)]
        samples: usize,
    },
    /// Start the gRPC server (built-in catalogue on 127.0.0.1:50051 unless told otherwise).
    ///
    /// Prints `listening on HOST:PORT` to stdout once bound; logs go to stderr (`RUST_LOG`).
    /// SIGINT or SIGTERM shut it down gracefully.
    Serve(ServeArgs),
    /// Load-test a server's Teleoperate stream: N streams at f Hz; RTT quantiles, throughput,
    /// missing and out-of-order replies.
    BenchClient(BenchArgs),
    /// Write the live view as one self-contained HTML page that plays back `path`, `resolve` and
    /// `demo` CSV files of the robot (in the world, if given) with a time slider, no server
    /// needed.
    View {
        #[command(flatten)]
        robot: RobotArgs,
        /// World file (TOML, world frame) to draw.
        #[arg(long)]
        world: Option<PathBuf>,
        /// The HTML file to write.
        #[arg(long, default_value = "view.html")]
        out: PathBuf,
    },
    /// Reproduce an experiment: `paper` runs the paper's §IV simulation.
    Demo {
        /// Which demo (only `paper`).
        #[arg(value_parser = ["paper"])]
        name: String,
        /// Directory for the CSV and SVG files.
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Listen address (`host:port`; port 0 picks a free one). Default 127.0.0.1:50051.
    #[arg(long)]
    addr: Option<String>,
    /// Server configuration TOML (address, robots, limits, resolver defaults, worlds, bearer
    /// tokens scoped to robots).
    #[arg(long)]
    config: Option<PathBuf>,
    /// TOML file of extra robots (overrides the configuration's `robots`).
    #[arg(long)]
    robots: Option<PathBuf>,
    /// Most concurrent teleoperation sessions.
    #[arg(long)]
    max_sessions: Option<usize>,
    /// Most obstacles in one world.
    #[arg(long)]
    max_obstacles: Option<usize>,
    /// Most waypoints in one PlanPath / ResolveBatch / ForwardKinematics call.
    #[arg(long)]
    max_path_length: Option<usize>,
    /// Largest message, bytes.
    #[arg(long)]
    max_message_bytes: Option<usize>,
    /// PEM certificate chain for TLS (with --tls-key; overrides the configuration's [tls]).
    #[arg(long, value_name = "FILE")]
    tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with --tls-cert).
    #[arg(long, value_name = "FILE")]
    tls_key: Option<PathBuf>,
    /// Runtime worker threads (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    workers: Option<u16>,
    /// Directory of the world store (overrides the configuration's `[store] dir`; default:
    /// the platform's local data directory, e.g. ~/.local/share/elbowroom).
    #[arg(long, value_name = "DIR", conflicts_with = "ephemeral")]
    data_dir: Option<PathBuf>,
    /// Keep worlds in memory only: nothing is read from or written to disk.
    #[arg(long)]
    ephemeral: bool,
    /// A store shared by a fleet of servers, `redis://[:password@]host:port/db` (overrides
    /// `[store] url`): worlds and command leases live there instead of on local disk.
    #[arg(long, value_name = "URL", conflicts_with_all = ["ephemeral", "data_dir"])]
    store: Option<String>,
    /// Serve Prometheus metrics on this address (`host:port`, `GET /metrics`); off by default.
    #[arg(long, value_name = "ADDR")]
    metrics_addr: Option<String>,
    /// Serve the live view in a browser on this address (`host:port`; overrides the
    /// configuration's `[web] addr`); off by default. Prints `web view on http://HOST:PORT/`.
    #[arg(long, value_name = "ADDR")]
    web_addr: Option<String>,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Server address, `host:port`.
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: String,
    /// Robot name.
    #[arg(long, default_value = "paper")]
    robot: String,
    /// Concurrent streams.
    #[arg(long, default_value_t = 4)]
    streams: usize,
    /// HTTP/2 connections the streams share, round robin; default one per stream.
    #[arg(long)]
    connections: Option<usize>,
    /// Connect with TLS, trusting the PEM certificate(s) in this file.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// With --tls-ca: the name the server's certificate must carry (default: the host of --addr).
    #[arg(long, requires = "tls_ca")]
    tls_domain: Option<String>,
    /// Commands per second per stream.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Seconds to send for.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Seed configuration q1..q7 (robot convention, rad), comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.3,0.6,-0.2,1.1,0.4,0.7,-0.3"
    )]
    seed: Vec<f64>,
    /// Bearer token (or the ELBOWROOM_TOKEN environment variable).
    #[arg(long, env = "ELBOWROOM_TOKEN")]
    token: Option<String>,
    /// Unary throughput instead: --streams concurrent callers send `Resolve` back to back
    /// (unpaced; --rate only sets the commanded dt) for --seconds.
    #[arg(long)]
    unary: bool,
    /// Runtime worker threads of the load generator (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    workers: Option<u16>,
    /// Heavy requests on another connection while the streams run: PlanPath callers and one
    /// PutWorld caller repeating their call (see --background-waypoints, --background-hull-points).
    #[arg(long, conflicts_with = "unary")]
    background: bool,
    /// With --background: concurrent PlanPath callers.
    #[arg(long, default_value_t = 2, requires = "background")]
    background_paths: usize,
    /// With --background: waypoints per PlanPath.
    #[arg(long, default_value_t = 100_000, requires = "background")]
    background_waypoints: usize,
    /// With --background: points of the PutWorld convex hull (0: no PutWorld).
    #[arg(long, default_value_t = 100_000, requires = "background")]
    background_hull_points: usize,
    /// With --background: a deadline for each PlanPath, milliseconds (the server logs how soon
    /// after it the work stopped).
    #[arg(long, requires = "background")]
    background_deadline_ms: Option<u64>,
    /// Live-view viewers while the streams run, each polling `/api/live` of --web-addr at
    /// 30 Hz as an open page does.
    #[arg(
        long,
        default_value_t = 0,
        conflicts_with = "unary",
        requires = "web_addr"
    )]
    viewers: usize,
    /// With --viewers: the server's live-view address (`serve --web-addr`), `host:port`.
    #[arg(long)]
    web_addr: Option<String>,
    /// Run the streams on a world holding a point cloud of this many points, replaced by name
    /// `--cloud-rate` times a second on another connection while they run (a depth camera).
    #[arg(long, conflicts_with = "unary")]
    cloud_points: Option<usize>,
    /// With --cloud-points: replacements per second.
    #[arg(long, default_value_t = 30.0, requires = "cloud_points")]
    cloud_rate: f64,
    /// With --cloud-points: how the points are sent, packed (`PointCloud.xyz`) or one `Vec3`
    /// message each (`PointCloud.points`).
    #[arg(long, default_value = "packed", value_parser = ["packed", "vec3"], requires = "cloud_points")]
    cloud_encoding: String,
}

#[derive(clap::Args)]
struct ResolveArgs {
    /// World file (TOML, or JSON by extension): planes and obstacles, world frame, metres.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Time step for rows without a dt column, seconds.
    #[arg(long, default_value_t = 0.01)]
    dt: f64,
    /// Distance kept from planes (on top of link radii) and obstacles, metres.
    #[arg(long, default_value_t = 0.02)]
    safety: f64,
    /// Largest elbow-angle rate, rad/s.
    #[arg(long, default_value_t = 2.0)]
    alpha_rate: f64,
}

impl ResolveArgs {
    fn settings(&self) -> ResolverSettings {
        ResolverSettings {
            safety_distance: self.safety,
            alpha_rate: self.alpha_rate,
            ..ResolverSettings::default()
        }
    }

    fn world(&self) -> Result<World, String> {
        match &self.world {
            Some(p) => load_world(p).map_err(|e| e.to_string()),
            None => Ok(World::new()),
        }
    }
}

fn catalogue(config: Option<&PathBuf>) -> Result<Catalogue, String> {
    match config {
        Some(p) => Catalogue::with_file(p).map_err(|e| e.to_string()),
        None => Ok(Catalogue::builtin()),
    }
}

fn run(args: Args) -> Result<(), String> {
    let stdin = BufReader::new(std::io::stdin().lock());
    let stdout = BufWriter::new(std::io::stdout().lock());
    match args.command {
        Command::Robots { config } => {
            use std::io::Write as _;
            let cat = catalogue(config.as_ref())?;
            let mut stdout = stdout;
            cli::write_robots(cat.robots(), &mut stdout).map_err(|e| e.to_string())?;
            for m in cat.robots() {
                if let Some(report) = cat.urdf_report(m.name()) {
                    writeln!(stdout, "{} (from URDF):\n{report}", m.name())
                        .map_err(|e| e.to_string())?;
                }
            }
            stdout.flush().map_err(|e| e.to_string())
        }
        Command::Fk { robot } => {
            let cat = catalogue(robot.config.as_ref())?;
            let model = cat.get(&robot.robot).map_err(|e| e.to_string())?;
            cli::run_fk(model, stdin, stdout).map_err(|e| e.to_string())
        }
        Command::Ik { robot, branch } => {
            let cat = catalogue(robot.config.as_ref())?;
            let model = cat.get(&robot.robot).map_err(|e| e.to_string())?;
            let branch = branch.map(|b| Branch::new(b).expect("clap checks 0..8"));
            cli::run_ik(model, branch, stdin, stdout).map_err(|e| e.to_string())
        }
        Command::Resolve { robot, resolve } => {
            let cat = catalogue(robot.config.as_ref())?;
            let model = cat.get(&robot.robot).map_err(|e| e.to_string())?;
            let world = resolve.world()?;
            resolve.settings().validate().map_err(|e| e.to_string())?;
            cli::run_resolve(model, &world, resolve.settings(), resolve.dt, stdin, stdout)
                .map_err(|e| e.to_string())
        }
        Command::Path {
            robot,
            resolve,
            samples,
        } => {
            let cat = catalogue(robot.config.as_ref())?;
            let model = cat.get(&robot.robot).map_err(|e| e.to_string())?;
            let world = resolve.world()?;
            let path = PathSettings {
                samples,
                ..PathSettings::default()
            };
            cli::run_path(
                model,
                &world,
                &resolve.settings(),
                &path,
                resolve.dt,
                stdin,
                stdout,
            )
            .map_err(|e| e.to_string())
        }
        Command::Serve(a) => serve(a),
        Command::View { robot, world, out } => {
            let cat = catalogue(robot.config.as_ref())?;
            let model = cat.get(&robot.robot).map_err(|e| e.to_string())?;
            let world = match &world {
                Some(p) => {
                    let f = load_world_file(p).map_err(|e| e.to_string())?;
                    let name = p
                        .file_stem()
                        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                    Some(elbowroom::web::scene::world_json(&name, &f.world))
                }
                None => None,
            };
            let page = elbowroom::web::page::offline_page(
                &elbowroom::web::scene::robot_json(model),
                world.as_ref(),
            );
            std::fs::write(&out, page).map_err(|e| format!("{}: {e}", out.display()))?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::BenchClient(a) => bench_client(a),
        Command::Demo { name: _, out } => {
            use std::io::Write as _;
            let mut stdout = stdout;
            for (amplitude, stem) in [(1.0, "paper"), (100.0, "paper_100mm")] {
                let report = run_paper_demo(amplitude, 0.5)?;
                report.write(&out, stem)?;
                writeln!(
                    stdout,
                    "{}\n  wrote {} and {}",
                    report.summary(),
                    out.join(format!("{stem}.csv")).display(),
                    out.join(format!("{stem}.svg")).display()
                )
                .and_then(|()| stdout.flush())
                .map_err(|e| e.to_string())?;
            }
            Ok(())
        }
    }
}

fn serve(a: ServeArgs) -> Result<(), String> {
    use elbowroom::service::config::{LimitsFile, ServeFile, TlsFile};
    use elbowroom::service::{Service, ServiceConfig, TlsIdentity};
    // Before any thread: world updates reuse their large buffers instead of faulting in
    // fresh pages each time.
    elbowroom::service::keep_freed_memory();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let file = match &a.config {
        Some(p) => ServeFile::load(p)?,
        None => ServeFile::default(),
    };
    let addr = a
        .addr
        .or(file.addr.clone())
        .unwrap_or_else(|| "127.0.0.1:50051".into());
    let flags_tls = TlsFile {
        cert: a.tls_cert,
        key: a.tls_key,
    };
    let tls_files = match flags_tls.pair("--tls-cert", "--tls-key")? {
        Some(p) => Some(p),
        None => file.tls.pair("[tls] cert", "[tls] key")?,
    };
    let tls = match &tls_files {
        Some((c, k)) => Some(TlsIdentity::from_pem_files(c, k)?),
        None => None,
    };
    let robots = a.robots.or(file.robots.clone());
    let cat = catalogue(robots.as_ref())?;
    let flags = LimitsFile {
        max_sessions: a.max_sessions,
        max_obstacles_per_world: a.max_obstacles,
        max_path_length: a.max_path_length,
        max_message_bytes: a.max_message_bytes,
        ..LimitsFile::default()
    };
    let mut config = ServiceConfig {
        limits: flags.apply(file.limits.apply(Default::default())),
        credentials: file.credentials(|v| std::env::var(v).ok())?,
        reflection: file.reflection.unwrap_or(true),
        timeouts: file.timeouts.apply(Default::default())?,
        ..ServiceConfig::default()
    };
    if let Some(d) = file.resolver.safety_distance {
        config.resolver.safety_distance = d;
    }
    if let Some(r) = file.resolver.alpha_rate {
        config.resolver.alpha_rate = r;
    }
    config
        .resolver
        .validate()
        .map_err(|e| format!("[resolver]: {e}"))?;
    // One start-up line says what this server holds, so a log shows what a client could use.
    // Tokens are secrets: only their names are logged.
    let robot_names: Vec<&str> = cat.robots().iter().map(|m| m.name()).collect();
    let world_names: Vec<&str> = file.worlds.keys().map(String::as_str).collect();
    let token_names: Vec<&str> = config
        .credentials
        .principals()
        .map(|p| p.name.as_str())
        .collect();
    let summary = format!(
        "robots [{}]; worlds [{}]; {}",
        robot_names.join(", "),
        world_names.join(", "),
        if token_names.is_empty() {
            "no authentication".to_owned()
        } else {
            format!("tokens [{}]", token_names.join(", "))
        }
    );
    let shared_url = a.store.clone().or(file.store.url.clone());
    let service = if let Some(url) = shared_url.filter(|_| !a.ephemeral && a.data_dir.is_none()) {
        let ttl = file.store.lease_ttl.unwrap_or(2.0);
        if !(0.2..=60.0).contains(&ttl) {
            return Err(format!("[store] lease_ttl: {ttl} s, must be 0.2 – 60"));
        }
        let ttl = std::time::Duration::from_secs_f64(ttl);
        let store =
            elbowroom::service::shared::RedisStore::open(&url).map_err(|e| e.to_string())?;
        let leases = elbowroom::access::shared_lease::SharedLeases::open(&url, ttl)?;
        Service::with_stores(
            cat,
            config,
            std::sync::Arc::new(store),
            std::sync::Arc::new(leases),
        )
        .map_err(|e| e.to_string())?
    } else if a.ephemeral || file.store.ephemeral == Some(true) {
        Service::new(cat, config)
    } else {
        let dir = match a.data_dir.or(file.store.dir.clone()) {
            Some(d) => d,
            None => elbowroom::service::store::default_data_dir().ok_or(
                "no local data directory on this platform: give --data-dir DIR or --ephemeral",
            )?,
        };
        let store = elbowroom::service::store::RedbStore::open(&dir).map_err(|e| e.to_string())?;
        Service::with_store(cat, config, std::sync::Arc::new(store)).map_err(|e| e.to_string())?
    };
    // World files seed names the store does not hold yet; a stored world (changed over gRPC
    // since, perhaps) is never overwritten by its file.
    for (name, path) in &file.worlds {
        if service.has_world(name) {
            tracing::info!(
                world = %name,
                file = %path.display(),
                "world kept as stored; its file seeds only a store without it"
            );
            continue;
        }
        let f = load_world_file(path).map_err(|e| e.to_string())?;
        match service.put_world(name, f.world, &f.robots) {
            Ok(()) => {}
            // Servers of a fleet starting together: another one seeded it first.
            Err(elbowroom::service::Error::Aborted(_)) => tracing::info!(
                world = %name,
                file = %path.display(),
                "world seeded by another server meanwhile; kept as stored"
            ),
            Err(e) => return Err(format!("world {name:?}: {e}")),
        }
    }
    let store_line = match service.store_location() {
        Some(l) => format!("worlds stored in {l}"),
        None => "worlds in memory only (--ephemeral)".to_owned(),
    };
    let metrics_addr = a.metrics_addr.clone();
    let web_addr = a.web_addr.clone().or(file.web.addr.clone());
    let rt = runtime(a.workers)?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&addr)
            .await
            .map_err(|e| format!("bind {addr}: {e}"))?;
        let bound = listener.local_addr().map_err(|e| e.to_string())?;
        let web = match &web_addr {
            Some(w) => {
                let l = tokio::net::TcpListener::bind(w)
                    .await
                    .map_err(|e| format!("bind --web-addr {w}: {e}"))?;
                let at = l.local_addr().map_err(|e| e.to_string())?;
                Some((l, at))
            }
            None => None,
        };
        // The handlers are in place before anyone can know the address: a SIGTERM sent as soon
        // as `listening on` is read drains the server instead of killing it.
        let shutdown = shutdown_signal()?;
        {
            use std::io::Write as _;
            let mut out = std::io::stdout().lock();
            writeln!(out, "listening on {bound}").map_err(|e| e.to_string())?;
            if let Some((_, at)) = &web {
                writeln!(out, "web view on http://{at}/").map_err(|e| e.to_string())?;
            }
            out.flush().map_err(|e| e.to_string())?;
        }
        if let Some((l, at)) = web {
            tracing::info!(%at, "live view on http://{at}/");
            // Watching starts before the first session can: the gRPC server is not serving yet.
            service.enable_web();
            let s = service.clone();
            // Ends with the process, after the gRPC server has drained.
            tokio::spawn(async move { s.serve_web(l, std::future::pending()).await });
        }
        match &tls_files {
            Some((cert, key)) => tracing::info!(
                %bound,
                cert = %cert.display(),
                key = %key.display(),
                "elbowroom serving over TLS"
            ),
            None => tracing::info!(%bound, "elbowroom serving (plaintext)"),
        }
        tracing::info!("{summary}; {store_line}");
        if let Some(m) = &metrics_addr {
            let l = tokio::net::TcpListener::bind(m)
                .await
                .map_err(|e| format!("bind --metrics-addr {m}: {e}"))?;
            let at = l.local_addr().map_err(|e| e.to_string())?;
            tracing::info!(%at, "Prometheus metrics on http://{at}/metrics");
            let s = service.clone();
            // Ends with the process, after the gRPC server has drained.
            tokio::spawn(async move { s.serve_metrics(l, std::future::pending()).await });
        }
        service
            .serve_with_tls(listener, tls, shutdown)
            .await
            .map_err(|e| format!("server: {e}"))?;
        tracing::info!("stopped");
        Ok(())
    })
}

/// A multi-threaded tokio runtime with `workers` threads (default: one per core).
fn runtime(workers: Option<u16>) -> Result<tokio::runtime::Runtime, String> {
    let mut b = tokio::runtime::Builder::new_multi_thread();
    if let Some(n) = workers {
        b.worker_threads(n.into());
    }
    b.enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

fn bench_client(a: BenchArgs) -> Result<(), String> {
    use elbowroom::bench_client::background::BackgroundLoad;
    use elbowroom::bench_client::{BenchSettings, run_bench, run_unary_bench};
    if !(a.rate.is_finite() && a.rate > 0.0 && a.seconds.is_finite() && a.seconds > 0.0) {
        return Err("--rate and --seconds must be finite and > 0".into());
    }
    let tls_ca_pem = a
        .tls_ca
        .as_ref()
        .map(|p| std::fs::read_to_string(p).map_err(|e| format!("--tls-ca {}: {e}", p.display())))
        .transpose()?;
    let scheme = if tls_ca_pem.is_some() {
        "https"
    } else {
        "http"
    };
    let settings = BenchSettings {
        endpoint: format!("{scheme}://{}", a.addr),
        robot: a.robot,
        seed: a.seed,
        streams: a.streams,
        connections: a.connections.unwrap_or(a.streams),
        tls_ca_pem,
        tls_domain: a.tls_domain,
        rate: a.rate,
        seconds: a.seconds,
        radius: 0.02,
        period: 2.0,
        token: a.token,
        background: a.background.then_some(BackgroundLoad {
            plan_paths: a.background_paths,
            waypoints: a.background_waypoints,
            hull_points: a.background_hull_points,
            deadline: a
                .background_deadline_ms
                .map(std::time::Duration::from_millis),
        }),
        viewers: (a.viewers > 0).then(|| (a.viewers, a.web_addr.clone().unwrap_or_default())),
        cloud: a
            .cloud_points
            .map(|points| elbowroom::bench_client::cloud::CloudLoad {
                points,
                rate: a.cloud_rate,
                encoding: if a.cloud_encoding == "vec3" {
                    elbowroom::bench_client::cloud::CloudEncoding::Vec3
                } else {
                    elbowroom::bench_client::cloud::CloudEncoding::Packed
                },
            }),
    };
    let rt = runtime(a.workers)?;
    if a.unary {
        let report = rt.block_on(run_unary_bench(&settings))?;
        println!(
            "unary Resolve: {} callers on {} connections x {} s against {}",
            settings.streams, settings.connections, settings.seconds, settings.endpoint
        );
        println!("{}", report.summary());
        return if report.errors.is_empty() {
            Ok(())
        } else {
            Err("some calls failed".into())
        };
    }
    let report = rt.block_on(run_bench(&settings))?;
    println!(
        "{} streams on {} connections x {} Hz x {} s against {}",
        settings.streams, settings.connections, settings.rate, settings.seconds, settings.endpoint
    );
    println!("{}", report.summary());
    if report.missing > 0 || report.out_of_order > 0 {
        return Err("missing or out-of-order replies".into());
    }
    Ok(())
}

/// A future that completes on SIGINT (Ctrl-C) or, on Unix, SIGTERM. The handlers are installed
/// here, when it is made, not when it is first polled.
fn shutdown_signal() -> Result<impl std::future::Future<Output = ()>, String> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut int =
            signal(SignalKind::interrupt()).map_err(|e| format!("SIGINT handler: {e}"))?;
        let mut term =
            signal(SignalKind::terminate()).map_err(|e| format!("SIGTERM handler: {e}"))?;
        Ok(async move {
            tokio::select! {
                _ = int.recv() => {},
                _ = term.recv() => {},
            }
        })
    }
    #[cfg(not(unix))]
    {
        Ok(async {
            let _ = tokio::signal::ctrl_c().await;
        })
    }
}

/// The x86-64 features this binary was compiled to assume (`.cargo/config.toml` builds for
/// x86-64-v3) that the CPU lacks, if any.
fn missing_cpu_features() -> Option<&'static str> {
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma"
    ))]
    if !(std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"))
    {
        return Some("AVX2 and FMA");
    }
    None
}

fn main() -> ExitCode {
    // Before anything else runs: code built for AVX2 would die with SIGILL, and say nothing.
    if let Some(features) = missing_cpu_features() {
        eprintln!(
            "elbowroom: this build needs a CPU with {features} (built for x86-64-v3); \
             rebuild for this one with RUSTFLAGS=\"-C target-cpu=native\" cargo build --release"
        );
        return ExitCode::FAILURE;
    }
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("elbowroom: {e}");
            ExitCode::FAILURE
        }
    }
}
