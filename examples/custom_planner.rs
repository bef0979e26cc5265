//! A planner of your own in the closed-loop benchmark: the README's snippet, runnable.
//! `cargo run --release --example custom_planner [-- standard]` (default suite: smoke).

use tinynav::sim::bench::{RunConfig, run_suite};
use tinynav::sim::{Observation, Planner, PlannerOutput, Suite};

/// Heads for the goal, but stops short of anything the depth image shows closer than 0.6 m in
/// the central columns.
struct Cautious;

impl Planner for Cautious {
    fn name(&self) -> String {
        "cautious-straight".into()
    }

    fn needs_depth(&self) -> bool {
        true // the runner renders only what a planner asks for
    }

    fn plan(&mut self, obs: &Observation<'_>) -> tinynav::Result<PlannerOutput> {
        let (w, h) = (640, 360);
        let blocked = (h / 3..h).any(|r| {
            (w / 2 - 40..w / 2 + 40).any(|c| {
                let z = obs.depth[r * w + c];
                z.is_finite() && z > 0.1 && z < 0.6
            })
        });
        Ok(if blocked {
            PlannerOutput::Rotate
        } else {
            PlannerOutput::Trajectory(vec![obs.goal]) // robot-frame points for the tracker
        })
    }
}

fn main() -> tinynav::Result<()> {
    let suite = std::env::args().nth(1).unwrap_or_else(|| "smoke".into());
    let report = run_suite(
        &Suite::named(&suite)?,
        &RunConfig::default(),
        &|| Ok(Box::new(Cautious)),
        true,
        &|done, total| eprint!("\r{done}/{total} episodes"),
    )?;
    eprintln!();
    println!("{}", report.markdown());
    Ok(())
}
