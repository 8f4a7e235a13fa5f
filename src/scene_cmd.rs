//! `umbrella scene list|show|generate`: the embedded scenes, any scene file, and seeded layouts.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Subcommand;
use planner::scene::{Scenario, builtin_names};

use crate::options::load_scene;

#[derive(Subcommand)]
pub(crate) enum SceneCmd {
    /// List the embedded scenes.
    List,
    /// Show a scene (embedded name or TOML file).
    Show {
        /// Scene name or file.
        scene: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Generate a random layout from a seed (scene TOML on stdout, or into a file).
    Generate(GenerateArgs),
}

/// Knobs of `umbrella scene generate` (see `planner::scene::generate`).
#[derive(clap::Args)]
pub(crate) struct GenerateArgs {
    /// Seed of the layout.
    #[arg(long)]
    seed: u64,
    /// Target speed as a fraction of the slowest capable robot's, in (0, 1).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().speed_fraction)]
    speed_fraction: f64,
    /// Waypoint noise σ on every visited graph node, m (>= 0).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().waypoint_noise)]
    noise: f64,
    /// Relative speed spread between trajectories, in [0, 1).
    #[arg(long, default_value_t = planner::scene::GeneratorParams::default().speed_spread)]
    spread: f64,
    /// Write the TOML to this file instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// Runs a `scene` subcommand.
pub(crate) fn run(action: SceneCmd) -> Result<()> {
    match action {
        SceneCmd::List => {
            for name in builtin_names() {
                let s = load_scene(name)?;
                println!("{name:10} {}", s.description.lines().next().unwrap_or(""));
            }
        }
        SceneCmd::Show { scene, json } => {
            let s = load_scene(&scene)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print_scene(&s);
            }
        }
        SceneCmd::Generate(args) => generate_scene(&args)?,
    }
    Ok(())
}

/// `umbrella scene generate`: a bad knob is an error naming its flag.
fn generate_scene(args: &GenerateArgs) -> Result<()> {
    use planner::scene::{GenerateError, GeneratorParams};
    let params = GeneratorParams {
        seed: args.seed,
        speed_fraction: args.speed_fraction,
        waypoint_noise: args.noise,
        speed_spread: args.spread,
    };
    let generated = planner::scene::generate(&params).map_err(|e| {
        let flag = match e {
            GenerateError::SpeedFraction(_) => "--speed-fraction: ",
            GenerateError::WaypointNoise(_) => "--noise: ",
            GenerateError::SpeedSpread(_) => "--spread: ",
            _ => "",
        };
        anyhow!("{flag}{e}")
    })?;
    match &args.output {
        Some(path) => std::fs::write(path, &generated.toml)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{}", generated.toml),
    }
    Ok(())
}

fn print_scene(s: &Scenario) {
    println!("{} — {}", s.name, s.description);
    println!(
        "workspace [{}, {}] × [{}, {}] m, {} obstacles",
        s.workspace.min.x,
        s.workspace.max.x,
        s.workspace.min.y,
        s.workspace.max.y,
        s.obstacles.len()
    );
    for t in &s.robot_types {
        let count = s
            .robots
            .iter()
            .filter(|r| s.robot_types[r.robot_type].name == t.name)
            .count();
        println!(
            "robot type {:4} ×{count}: {:.1} m/s, {:?}, actions [{}]",
            t.name,
            t.max_speed,
            t.mobility,
            t.actions.join(", ")
        );
    }
    for t in &s.targets {
        println!(
            "target {:3} {:16} speed {:.2} m/s, appears at {} s",
            t.name,
            t.kind,
            t.motion.nominal_speed(),
            t.appears_at
        );
    }
    for c in &s.collaborations {
        println!(
            "collaboration {:10} [{}] for {} s",
            c.name,
            c.actions.join(", "),
            c.duration
        );
    }
    for t in &s.tasks {
        println!("task {:6} at {:5.1} s: {}", t.name, t.release, t.formula);
    }
    for r in &s.rules {
        println!(
            "rule {:6} when {{{}}} then {}",
            r.name,
            r.when.join(", "),
            r.then
        );
    }
}
