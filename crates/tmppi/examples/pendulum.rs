//! Swing gym's Pendulum-v1 up with plain MPPI, at the settings of pytorch_mppi's own
//! `tests/pendulum.py`: a user-written dynamics and cost, written once for one sample
//! and for the SIMD lanes.
//!
//! θ = 0 is upright. θ̇' = clip(θ̇ + (3g/(2l) sin θ + 3/(ml²) u) dt, ±8), θ' = θ + θ̇' dt,
//! |u| ≤ 2 N·m, dt = 0.05 s, g = 10, m = l = 1; the torque is too small to lift the
//! pendulum directly, so MPPI has to pump. Stage cost: wrap(θ)² + 0.1 θ̇² on the next
//! state. pytorch_mppi's example: K = 100, H = 15, λ = 1, `noise_sigma = 10` (a
//! covariance, so σ = √10 here), plan shifted with zeros, control-cost term on.
//!
//! Run with `cargo run --release -p tmppi --example pendulum [-- K [--threads N|none]]` (K defaults to the
//! example's 100). `bench/peers/pendulum.py` runs the same closed loop with
//! pytorch_mppi from the same starts and compares the two (see the README).

use std::f32::consts::PI;
use std::time::Instant;

use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Real, Stage};

const DT: Real = 0.05;
/// The first commands of an episode that its ms per command leaves out.
const UNTIMED: usize = 5;

/// The pendulum: x = [θ, θ̇], u = [torque].
struct Pendulum;

impl Dynamics for Pendulum {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-2.0, 2.0)])
    }
    #[inline(always)]
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let (g, m, l) = (10.0, 1.0, 1.0);
        let accel = x[0].sin() * (3.0 * g / (2.0 * l)) + u[0] * (3.0 / (m * l * l));
        next[1] = (x[1] + accel * DT).clamp(-8.0, 8.0);
        next[0] = x[0] + next[1] * DT;
    }
}

/// pytorch_mppi's running cost: wrap(θ)² + 0.1 θ̇².
struct Upright;

impl Cost for Upright {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], _u: &[R], _t: usize) -> Stage<R> {
        Stage::new(x[0].wrap_angle().square() + x[1].square() * 0.1)
    }
}

/// One closed-loop episode of `steps` steps from `start` with seed `seed`: the summed
/// cost wrap(θ)² + 0.1 θ̇² + 0.001 u² of every reached state and applied torque, whether
/// the last 20 states are all within 0.1 rad of upright, the last state, and the mean
/// wall time of `command` in ms after the first `UNTIMED` commands.
fn episode(
    mppi: &mut Mppi<Pendulum, Upright>,
    start: [Real; 2],
    seed: u64,
    steps: usize,
    mut report: impl FnMut(usize, &[Real; 2], &Mppi<Pendulum, Upright>),
) -> Result<(Real, bool, [Real; 2], f64), tmppi::StateError> {
    mppi.reset(seed);
    let (mut x, mut next, mut cost, mut upright) = (start, [0.0; 2], 0.0, true);
    let mut command_s = 0.0;
    for step in 0..steps {
        let started = Instant::now();
        let u = mppi.command(&x)?[0];
        if step >= UNTIMED {
            command_s += started.elapsed().as_secs_f64();
        }
        Pendulum.step(&x, &[u], 0, &mut next);
        cost += Upright.stage(&next, &[u], 0).cost + 0.001 * u * u;
        x = next;
        report(step, &x, mppi);
        upright &= step + 20 < steps || x[0].wrap_angle().abs() < 0.1;
    }
    let timed = steps.saturating_sub(UNTIMED).max(1);
    Ok((cost, upright, x, command_s * 1e3 / timed as f64))
}

/// `pendulum [K]`: one episode from hanging down, printed; `pendulum K --starts FILE
/// --seeds N [--steps S]`: every start of FILE (lines "θ,θ̇") with seeds 0..N, episodes of
/// S steps (200), one CSV line each with the ms per command (`bench/peers/pendulum.py`
/// compares them with pytorch_mppi's, and times them).
fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let samples = match args.first() {
        Some(k) => k
            .parse()
            .map_err(|e| format!("K must be a count: {k:?}: {e}"))?,
        None => 100,
    };
    let option = |name: &str| {
        let i = args.iter().position(|a| a == name)?;
        args.get(i + 1).cloned()
    };
    // `--threads N` (MppiConfig::threads = Some(N)) or `--threads none` (the caller's
    // rayon pool, the plain config's default).
    let plain = MppiConfig::plain(&[10f32.sqrt()]);
    let threads = match option("--threads").as_deref() {
        None => plain.threads,
        Some("none") => None,
        Some(n) => Some(n.parse().map_err(|e| format!("--threads {n:?}: {e}"))?),
    };
    let config = MppiConfig {
        samples,
        horizon: 15,
        threads,
        ..plain
    };
    let mut mppi = Mppi::new(config, Pendulum, Upright)?;
    if let Some(file) = option("--starts") {
        let seeds: u64 = option("--seeds").unwrap_or("5".into()).parse()?;
        let steps: usize = option("--steps").unwrap_or("200".into()).parse()?;
        let text = std::fs::read_to_string(&file).map_err(|e| format!("{file}: {e}"))?;
        println!("start,seed,cost,upright,ms_per_command");
        for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
            let values: Vec<Real> = line
                .split(',')
                .map(|v| v.trim().parse())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("{file} line {}: {line:?}: {e}", i + 1))?;
            let [theta, omega] = values[..] else {
                return Err(format!("{file} line {}: expected θ,θ̇, got {line:?}", i + 1).into());
            };
            for seed in 0..seeds {
                let (cost, upright, _, ms) =
                    episode(&mut mppi, [theta, omega], seed, steps, |_, _, _| {})?;
                println!("{i},{seed},{cost},{},{ms}", u8::from(upright));
            }
        }
        return Ok(());
    }
    // Hanging down, swinging: pytorch_mppi's start.
    let mut planning_ms = 0.0;
    let (cost, upright, x, _) = episode(&mut mppi, [PI, 1.0], 0, 200, |step, x, mppi| {
        let s = mppi.solution();
        planning_ms += s.planning_time.as_secs_f64() * 1e3 / 200.0;
        if step % 20 == 0 {
            println!(
                "step {step:3}  angle from top {:6.2} rad  torque {:5.2}  min cost {:8.2}  ESS {:6.1}  {:.3} ms",
                x[0].wrap_angle(),
                s.control(0)[0],
                s.min_cost,
                s.effective_sample_size,
                s.planning_time.as_secs_f64() * 1e3
            );
        }
    })?;
    println!(
        "K = {samples}, threads {threads:?}: final angle from top {:.3} rad; cost {cost:.1}; upright over the last 20 steps: {upright}; {planning_ms:.4} ms per step",
        x[0].wrap_angle()
    );
    if !upright {
        return Err("the pendulum did not end upright".into());
    }
    Ok(())
}
