//! A model as a program ([`tmppi::program`]) plans exactly as the same model written in
//! Rust with the same operations: the same bits, on one thread and on two.

use tmppi::program::{Model, Op, Program};
use tmppi::{
    ControlBounds, Controller, Cost, Dynamics, Mppi, MppiConfig, Num, Real, Stage, VectorUnit,
};

const DT: Real = 0.05;
const TAU: Real = std::f32::consts::TAU;
const PI: Real = std::f32::consts::PI;

/// Gym's pendulum, with the operations numpy code computes: θ̇' = clip(θ̇ + (15 sin θ +
/// 3 clip(u, ±2)) dt, ±8), θ' = θ + θ̇' dt; stage cost ((θ + π) mod 2π − π)² + 0.1 θ̇² +
/// 0.001 u², the mod as a − ⌊a / b⌋ b.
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
    fn step<R: Num>(&self, x: &[R], u: &[R], _t: usize, next: &mut [R]) {
        let u = u[0].max(R::splat(-2.0)).min(R::splat(2.0));
        let accel = R::splat(15.0) * x[0].sin() + R::splat(3.0) * u;
        let thdot = (x[1] + accel * R::splat(DT))
            .max(R::splat(-8.0))
            .min(R::splat(8.0));
        next[0] = x[0] + thdot * R::splat(DT);
        next[1] = thdot;
    }
}

impl Cost for Pendulum {
    fn stage<R: Num>(&self, x: &[R], u: &[R], _t: usize) -> Stage<R> {
        let a = x[0] + R::splat(PI);
        let wrapped = a - (a / R::splat(TAU)).floor() * R::splat(TAU) - R::splat(PI);
        let cost =
            wrapped * wrapped + R::splat(0.1) * (x[1] * x[1]) + R::splat(0.001) * (u[0] * u[0]);
        Stage::new(cost)
    }
}

/// The same, as programs (what the tracer makes of the numpy code).
fn pendulum_program() -> Model {
    use Op::*;
    let dims = (2, 1, 0);
    let dynamics = Program::new(
        vec![
            State(0),
            State(1),
            Control(0),
            Const(-2.0),
            Max(2, 3),
            Const(2.0),
            Min(4, 5), // 6: u clipped
            Sin(0),
            Const(15.0),
            Mul(8, 7),
            Const(3.0),
            Mul(10, 6),
            Add(9, 11), // 12: accel
            Const(DT),
            Mul(12, 13),
            Add(1, 14),
            Const(-8.0),
            Max(15, 16),
            Const(8.0),
            Min(17, 18), // 19: θ̇'
            Mul(19, 13),
            Add(0, 20), // 21: θ'
        ],
        vec![21, 19],
        dims,
    )
    .unwrap();
    let stage = Program::new(
        vec![
            State(0),
            State(1),
            Control(0),
            Const(PI),
            Add(0, 3), // 4: a
            Const(TAU),
            Div(4, 5),
            Floor(6),
            Mul(7, 5),
            Sub(4, 8),
            Sub(9, 3), // 10: wrapped
            Mul(10, 10),
            Mul(1, 1),
            Const(0.1),
            Mul(13, 12),
            Add(11, 14),
            Mul(2, 2),
            Const(0.001),
            Mul(17, 16),
            Add(15, 18),
        ],
        vec![19],
        dims,
    )
    .unwrap();
    Model::new(dynamics, stage, None, Pendulum.control_bounds(), vec![]).unwrap()
}

/// The plans of a 30-step closed loop from hanging down, as bits.
fn closed_loop<D: Dynamics + Clone, C: Cost>(
    dynamics: D,
    cost: C,
    threads: usize,
    unit: VectorUnit,
) -> Vec<u32> {
    let config = MppiConfig {
        samples: 300,
        horizon: 15,
        threads: Some(threads),
        chunk_size: 32,
        vector_unit: unit,
        control_cost: true,
        ..MppiConfig::plain(&[10f32.sqrt()])
    };
    let mut mppi = Mppi::new(config, dynamics.clone(), cost).unwrap();
    mppi.reset(3);
    let (mut x, mut next, mut bits) = ([PI, 0.0], [0.0; 2], Vec::new());
    for _ in 0..30 {
        let u = mppi.command(&x).unwrap()[0];
        bits.extend(mppi.solution().plan.iter().map(|v| v.to_bits()));
        dynamics.step(&x, &[u], 0, &mut next);
        x = next;
    }
    bits
}

impl Clone for Pendulum {
    fn clone(&self) -> Self {
        Pendulum
    }
}

#[test]
fn a_program_plans_as_the_same_model_in_rust_on_one_and_two_threads() {
    let program = pendulum_program();
    for unit in [VectorUnit::Avx512, VectorUnit::Avx2, VectorUnit::Baseline] {
        let rust = closed_loop(Pendulum, Pendulum, 1, unit);
        for threads in [1, 2] {
            let traced = closed_loop(program.clone(), program.clone(), threads, unit);
            assert!(
                traced == rust,
                "{unit}, {threads} threads: the plans differ"
            );
        }
    }
}

#[test]
fn exp_ln_tanh_and_atan2_plan_the_same_bits_on_every_vector_unit_and_thread_count() {
    use Op::*;
    let dims = (2, 1, 0);
    // x' = (x0 + tanh(u) dt, x1 + atan2(x1, x0) dt); cost exp(−x0²) + ln(1 + x1²).
    let dynamics = Program::new(
        vec![
            State(0),
            State(1),
            Control(0),
            Tanh(2),
            Const(DT),
            Mul(3, 4),
            Add(0, 5),
            Atan2(1, 0),
            Mul(7, 4),
            Add(1, 8),
        ],
        vec![6, 9],
        dims,
    )
    .unwrap();
    let stage = Program::new(
        vec![
            State(0),
            State(1),
            Mul(0, 0),
            Neg(2),
            Exp(3),
            Mul(1, 1),
            Const(1.0),
            Add(5, 6),
            Ln(7),
            Add(4, 8),
        ],
        vec![9],
        dims,
    )
    .unwrap();
    let model = Model::new(dynamics, stage, None, Pendulum.control_bounds(), vec![]).unwrap();
    let reference = closed_loop(model.clone(), model.clone(), 1, VectorUnit::Baseline);
    for unit in [VectorUnit::Avx512, VectorUnit::Avx2, VectorUnit::Baseline] {
        for threads in [1, 2] {
            let bits = closed_loop(model.clone(), model.clone(), threads, unit);
            assert!(
                bits == reference,
                "{unit}, {threads} threads: the plans differ"
            );
        }
    }
}
