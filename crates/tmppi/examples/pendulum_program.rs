//! The interpreter's cost: gym's pendulum as the numpy tracer writes
//! `examples/python/pendulum.py` (the same operations, `%` and the 0.001 u² term
//! included, as a [`tmppi::program::Model`]), planned against the same model written in
//! Rust with the same operations, in turns on one thread: ms per planning step and the
//! ratio, and whether the two planned the same controls bit for bit.
//!
//! Run with `cargo run --release -p tmppi --example pendulum_program [-- K [ROUNDS]]`
//! (K defaults to 1000, rounds of 200 steps to 5).

use std::f32::consts::PI;
use std::time::Instant;

use tmppi::program::{Model, Op, Program};
use tmppi::{ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Real, Stage};

const DT: Real = 0.05;
const TWO_PI: Real = 2.0 * PI;

/// The pendulum's dynamics and cost as the tracer's operations, in the tracer's order.
fn traced() -> Model {
    use Op::*;
    let dynamics = vec![
        State(0),
        State(1),
        Control(0),
        Const(-2.0),
        Max(2, 3),
        Const(2.0),
        Min(4, 5), // u = clip(u, -2, 2)
        Sin(0),
        Const(15.0),
        Mul(8, 7),
        Const(3.0),
        Mul(10, 6),
        Add(9, 11),
        Const(DT),
        Mul(12, 13),
        Add(1, 14),
        Const(-8.0),
        Max(15, 16),
        Const(8.0),
        Min(17, 18), // θ̇' = clip(θ̇ + (15 sin θ + 3u) dt, -8, 8)
        Mul(19, 13),
        Add(0, 20), // θ' = θ + θ̇' dt
    ];
    let stage = vec![
        State(0),
        State(1),
        Control(0),
        Const(PI),
        Add(0, 3),
        Const(TWO_PI),
        Div(4, 5),
        Floor(6),
        Mul(7, 5),
        Sub(4, 8), // (θ + π) % 2π
        Sub(9, 3),
        Mul(10, 10),
        Mul(1, 1),
        Const(0.1),
        Mul(13, 12),
        Add(11, 14),
        Mul(2, 2),
        Const(0.001),
        Mul(17, 16),
        Add(15, 18),
    ];
    let program = |ops, outputs| Program::new(ops, outputs, (2, 1, 0)).expect("a valid program");
    Model::new(
        program(dynamics, vec![21, 19]),
        program(stage, vec![19]),
        None,
        ControlBounds::new(&[(-2.0, 2.0)]),
        vec![],
    )
    .expect("a valid model")
}

/// The same operations written in Rust.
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
        let u = u[0].max(-2.0).min(2.0);
        let omega = (x[1] + (x[0].sin() * 15.0 + u * 3.0) * DT)
            .max(-8.0)
            .min(8.0);
        next[0] = x[0] + omega * DT;
        next[1] = omega;
    }
}

impl Cost for Pendulum {
    #[inline(always)]
    fn stage<R: Num>(&self, x: &[R], u: &[R], _t: usize) -> Stage<R> {
        let shifted = x[0] + PI;
        let wrapped = shifted - (shifted / TWO_PI).floor() * TWO_PI - PI;
        Stage::new(wrapped * wrapped + x[1] * x[1] * 0.1 + u[0] * u[0] * 0.001)
    }
}

/// 200 steps from hanging down: the ms per planning step and the controls applied.
fn episode<D: Dynamics, C: Cost>(mppi: &mut Mppi<D, C>) -> (f64, Vec<Real>) {
    mppi.reset(0);
    let (mut x, mut next, mut controls, mut ms) = ([PI, 0.0], [0.0; 2], Vec::new(), 0.0);
    for _ in 0..200 {
        let started = Instant::now();
        let u = mppi.command(&x).expect("a finite state")[0];
        ms += started.elapsed().as_secs_f64() * 1e3 / 200.0;
        Pendulum.step(&x, &[u], 0, &mut next);
        x = next;
        controls.push(u);
    }
    (ms, controls)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().map_err(|e| format!("{a:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let (samples, rounds) = (
        args.first().copied().unwrap_or(1000),
        args.get(1).copied().unwrap_or(5),
    );
    let config = MppiConfig {
        samples,
        horizon: 15,
        threads: Some(1),
        u_init: vec![0.0],
        ..MppiConfig::plain(&[10f32.sqrt()])
    };
    let mut program = Mppi::new(config.clone(), traced(), traced())?;
    let mut native = Mppi::new(config, Pendulum, Pendulum)?;
    println!("K = {samples}, H = 15, one thread: ms per planning step");
    for round in 0..rounds {
        let (program_ms, program_u) = episode(&mut program);
        let (native_ms, native_u) = episode(&mut native);
        println!(
            "round {round}: program {program_ms:.4}, Rust {native_ms:.4}, ratio {:.2}, same controls: {}",
            program_ms / native_ms,
            program_u == native_u
        );
    }
    Ok(())
}
