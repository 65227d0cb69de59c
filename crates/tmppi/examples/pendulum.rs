//! Swing a pendulum up with MPPI: a user-written dynamics and cost in closed loop.
//!
//! θ = 0 is upright. θ̈ = 3g/(2l) sin θ + 3/(ml²) u, |u| ≤ 2 N·m, |θ̇| ≤ 8 rad/s,
//! dt = 0.05 s; the torque limit is too small to lift it directly, so MPPI has to pump.
//! Run with `cargo run --release -p tmppi --example pendulum`.

use std::f32::consts::PI;

use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Real, WarmStartKind};

const DT: Real = 0.05;

struct Pendulum;

impl Dynamics for Pendulum {
    fn state_dim(&self) -> usize {
        2 // [θ, θ̇]
    }
    fn control_dim(&self) -> usize {
        1 // torque
    }
    fn control_bounds(&self) -> ControlBounds {
        ControlBounds::new(&[(-2.0, 2.0)])
    }
    fn step(&self, x: &[Real], u: &[Real], next: &mut [Real]) {
        let (g, m, l) = (10.0, 1.0, 1.0);
        let omega = x[1] + (3.0 * g / (2.0 * l) * x[0].sin() + 3.0 / (m * l * l) * u[0]) * DT;
        next[1] = omega.clamp(-8.0, 8.0);
        next[0] = x[0] + next[1] * DT;
    }
}

/// Angle from upright, in [−π, π).
fn angle_from_top(theta: Real) -> Real {
    (theta + PI).rem_euclid(2.0 * PI) - PI
}

struct Upright;

impl Cost for Upright {
    fn stage(&self, x: &[Real], u: &[Real], _t: usize) -> Real {
        angle_from_top(x[0]).powi(2) + 0.1 * x[1] * x[1] + 0.001 * u[0] * u[0]
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let config = MppiConfig {
        samples: 1000,
        horizon: 15,
        temperature: 1.0,
        noise_sigma: vec![2.0],
        exploration: 0.0,
        warm_start: WarmStartKind::Shift,
        ..Default::default()
    };
    let mut mppi = Mppi::new(config, Pendulum, Upright)?;
    mppi.reset(0);
    let mut x = [PI, 0.0]; // hanging down, at rest
    let mut next = [0.0; 2];
    let mut upright_steps = 0;
    for step in 0..200 {
        let u = mppi.command(&x)?;
        Pendulum.step(&x, u, &mut next);
        x = next;
        let s = mppi.solution();
        if step % 20 == 0 {
            println!(
                "step {step:3}  angle from top {:6.2} rad  torque {:5.2}  min cost {:8.2}  ESS {:6.1}  {:.3} ms",
                angle_from_top(x[0]),
                s.control(0)[0],
                s.min_cost,
                s.effective_sample_size,
                s.planning_time.as_secs_f64() * 1e3
            );
        }
        if angle_from_top(x[0]).abs() < 0.3 {
            upright_steps += 1;
        }
    }
    let up = angle_from_top(x[0]).abs() < 0.3;
    println!(
        "final angle from top {:.3} rad; upright for {upright_steps} of 200 steps",
        angle_from_top(x[0])
    );
    if !up {
        return Err("the pendulum did not end upright".into());
    }
    Ok(())
}
