//! One simulated trip as a CSV time series, to see what a matrix does between
//! the summary metrics: `cargo run --release --example trip_trace --
//! left_turn snow 1,0.1,0,1,0.1,1 > trace.csv`.

use drivetune::eval::DriveContext;
use drivetune::policy::ActionMatrix;
use drivetune::sim::{Weather, run_trip};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scenario, weather, matrix] = args.as_slice() else {
        anyhow::bail!("usage: trip_trace SCENARIO WEATHER kp,ki,kd,w_lat,w_heading,w_steer");
    };
    let ctx = DriveContext::shipped()?;
    let sc = ctx
        .scenarios
        .iter()
        .find(|s| s.name() == scenario)
        .ok_or_else(|| anyhow::anyhow!("no scenario {scenario}"))?;
    let weather: Weather = weather.parse().map_err(|e: String| anyhow::anyhow!(e))?;
    let matrix: ActionMatrix = matrix.parse()?;
    let at = drivetune::copilot::Situation::new(Some(sc.kind), Some(weather));
    let road = drivetune::copilot::Camera::simulated().road(&at);
    let log = run_trip(&ctx.trip_setup(sc, weather, road, matrix, 1));
    println!("t,s,vx,v_ref,ax,accel_cmd,ay,steer,steer_cmd,e_y,lead_gap,closing");
    for p in &log.samples {
        println!(
            "{:.2},{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.4},{},{}",
            p.t,
            p.s,
            p.vx,
            p.v_ref,
            p.ax,
            p.accel_cmd,
            p.ay,
            p.steer,
            p.steer_cmd,
            p.e_y,
            p.lead_gap.map_or(String::new(), |g| format!("{g:.3}")),
            p.closing_speed.map_or(String::new(), |c| format!("{c:.3}")),
        );
    }
    eprintln!("{:?} after {} samples", log.end, log.samples.len());
    Ok(())
}
