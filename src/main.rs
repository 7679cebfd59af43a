//! The `elbowroom` command line. Thin: parse arguments, load the catalogue, dispatch.

use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use elbowroom::cli;
use elbowroom::kinematics::Branch;
use elbowroom::robot::Catalogue;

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
            let cat = catalogue(config.as_ref())?;
            cli::write_robots(cat.robots(), stdout).map_err(|e| e.to_string())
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
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("elbowroom: {e}");
            ExitCode::FAILURE
        }
    }
}
