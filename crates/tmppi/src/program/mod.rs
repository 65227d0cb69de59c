//! A model as data: a flat list of operations over registers, evaluated over any
//! [`Num`], so that a model traced in another language (the Python module's numpy
//! tracer) runs inside the planner's native lane kernels, with the native noise,
//! weights, candidates and threads, and the same bits on every vector unit.
//!
//! Operation i writes register i (single assignment); its operands are earlier
//! registers. A [`Program`] is validated once, when it is made ([`Program::new`]): every
//! operand refers to an earlier register, every input index is within its dimension,
//! and the outputs exist. [`Model`] is three programs, the dynamics (n outputs: the next
//! state), the stage cost (one output, on the state reached and the control) and an
//! optional terminal cost, as a [`Dynamics`] and a [`Cost`].
//!
//! ```
//! use tmppi::program::{Model, Op, Program};
//! use tmppi::{ControlBounds, Controller, Mppi, MppiConfig};
//!
//! // x' = x + 0.1·u, stage cost (x' − 1)².
//! let dynamics = Program::new(
//!     vec![Op::State(0), Op::Control(0), Op::Const(0.1), Op::MulAdd(1, 2, 0)],
//!     vec![3],
//!     (1, 1, 0),
//! )?;
//! let stage = Program::new(
//!     vec![Op::State(0), Op::Const(-1.0), Op::Add(0, 1), Op::Mul(2, 2)],
//!     vec![3],
//!     (1, 1, 0),
//! )?;
//! let model = Model::new(dynamics, stage, None, ControlBounds::new(&[(-1.0, 1.0)]), vec![])?;
//! let config = MppiConfig { samples: 200, horizon: 10, noise_sigma: vec![0.5], ..Default::default() };
//! let mut mppi = Mppi::new(config, model.clone(), model)?;
//! mppi.reset(42);
//! let mut x = 0.0;
//! for _ in 0..40 {
//!     x += mppi.command(&[x])?[0] * 0.1;
//! }
//! assert!((x - 1.0).abs() < 0.1, "x = {x}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod lower;

use std::cell::Cell;

use serde::{Deserialize, Serialize};

use crate::{ControlBounds, Cost, Dynamics, Lanes, Mask, Num, Real, Stage};

/// The blocks of lanes a [`Model`] steps side by side ([`Dynamics::blocks_together`]),
/// 256 samples: each instruction's dispatch is paid once for them all, and with the
/// registers reused, a program of a few dozen live values stays in the core's first
/// cache.
pub const BLOCKS_TOGETHER: usize = crate::MAX_BLOCKS_TOGETHER;

/// A register: the index of the operation that writes it.
pub type Reg = u32;

/// The most operations a program may hold: its registers live on the stack of each
/// evaluation, one lane vector each.
pub const MAX_OPERATIONS: usize = 512;

/// One operation of a [`Program`]. Comparisons and the logical operations give 1.0
/// (true) or 0.0 (false); [`Op::Select`] takes `yes` where its condition is not 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Op {
    /// A constant.
    Const(Real),
    /// Entry i of the state.
    State(u32),
    /// Entry i of the control.
    Control(u32),
    /// Parameter i (set per episode, [`Model::params_mut`]).
    Param(u32),
    /// The horizon step t.
    Step,
    /// a + b.
    Add(Reg, Reg),
    /// a − b.
    Sub(Reg, Reg),
    /// a · b.
    Mul(Reg, Reg),
    /// a / b.
    Div(Reg, Reg),
    /// a · b + c, rounded once.
    MulAdd(Reg, Reg, Reg),
    /// −a.
    Neg(Reg),
    /// |a|.
    Abs(Reg),
    /// √a.
    Sqrt(Reg),
    /// ⌊a⌋.
    Floor(Reg),
    /// sin a ([`crate::fastmath::sin_cos`]).
    Sin(Reg),
    /// cos a.
    Cos(Reg),
    /// tan a.
    Tan(Reg),
    /// e^a ([`crate::fastmath::exp`]).
    Exp(Reg),
    /// ln a ([`crate::fastmath::ln`]).
    Ln(Reg),
    /// tanh a ([`crate::fastmath::tanh`]).
    Tanh(Reg),
    /// atan2(a, b): the angle of (b, a) ([`crate::fastmath::atan2`]).
    Atan2(Reg, Reg),
    /// The smaller of a and b.
    Min(Reg, Reg),
    /// The larger of a and b.
    Max(Reg, Reg),
    /// a < b.
    Lt(Reg, Reg),
    /// a ≤ b.
    Le(Reg, Reg),
    /// a > b.
    Gt(Reg, Reg),
    /// a ≥ b.
    Ge(Reg, Reg),
    /// a and b (both not 0).
    And(Reg, Reg),
    /// a or b.
    Or(Reg, Reg),
    /// not a.
    Not(Reg),
    /// `yes` where `condition` is not 0, else `no`.
    Select(Reg, Reg, Reg),
}

impl Op {
    /// The registers it reads.
    fn operands(&self) -> impl Iterator<Item = Reg> {
        let (a, b, c) = match *self {
            Op::Const(_) | Op::State(_) | Op::Control(_) | Op::Param(_) | Op::Step => {
                (None, None, None)
            }
            Op::Neg(a)
            | Op::Abs(a)
            | Op::Sqrt(a)
            | Op::Floor(a)
            | Op::Sin(a)
            | Op::Cos(a)
            | Op::Tan(a)
            | Op::Exp(a)
            | Op::Ln(a)
            | Op::Tanh(a) => (Some(a), None, None),
            Op::Not(a) => (Some(a), None, None),
            Op::Add(a, b)
            | Op::Sub(a, b)
            | Op::Mul(a, b)
            | Op::Div(a, b)
            | Op::Min(a, b)
            | Op::Max(a, b)
            | Op::Lt(a, b)
            | Op::Le(a, b)
            | Op::Gt(a, b)
            | Op::Ge(a, b)
            | Op::And(a, b)
            | Op::Or(a, b)
            | Op::Atan2(a, b) => (Some(a), Some(b), None),
            Op::MulAdd(a, b, c) | Op::Select(a, b, c) => (Some(a), Some(b), Some(c)),
        };
        [a, b, c].into_iter().flatten()
    }
}

/// Why a program or a model cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProgramError {
    /// An operation reads a register not written before it.
    #[error(
        "operation {index} ({op:?}) reads register {register}, which no earlier operation writes"
    )]
    Operand {
        /// The operation's index.
        index: usize,
        /// The operation.
        op: Op,
        /// The register read.
        register: Reg,
    },
    /// An input index is beyond its dimension.
    #[error("operation {index} ({op:?}) reads beyond the {dim} {what}")]
    Input {
        /// The operation's index.
        index: usize,
        /// The operation.
        op: Op,
        /// `state entries`, `control entries` or `parameters`.
        what: &'static str,
        /// Their count.
        dim: usize,
    },
    /// An output names a register the program does not write, or the count is wrong.
    #[error("{0}")]
    Outputs(String),
    /// A constant is NaN or infinite.
    #[error("operation {index} is the constant {value}: constants must be finite")]
    Constant {
        /// The operation's index.
        index: usize,
        /// The value.
        value: Real,
    },
    /// More operations than [`MAX_OPERATIONS`].
    #[error("the program has {0} operations, more than the {MAX_OPERATIONS} a program may hold")]
    TooLarge(usize),
}

/// A validated list of operations and the registers it outputs (see the module).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Program {
    ops: Vec<Op>,
    outputs: Vec<Reg>,
    /// The operations lowered for evaluation ([`lower`]).
    #[serde(skip)]
    code: lower::Code,
}

impl Program {
    /// The program of `ops` with outputs `outputs`, for inputs of dimensions `(n, m,
    /// parameters)`: validated (see [`ProgramError`]).
    pub fn new(
        ops: Vec<Op>,
        outputs: Vec<Reg>,
        (n, m, params): (usize, usize, usize),
    ) -> Result<Self, ProgramError> {
        if ops.len() > MAX_OPERATIONS {
            return Err(ProgramError::TooLarge(ops.len()));
        }
        for (index, op) in ops.iter().enumerate() {
            if let Some(register) = op.operands().find(|&r| r as usize >= index) {
                return Err(ProgramError::Operand {
                    index,
                    op: *op,
                    register,
                });
            }
            let input = match *op {
                Op::State(i) => Some((i, "state entries", n)),
                Op::Control(i) => Some((i, "control entries", m)),
                Op::Param(i) => Some((i, "parameters", params)),
                Op::Const(value) if !value.is_finite() => {
                    return Err(ProgramError::Constant { index, value });
                }
                _ => None,
            };
            if let Some((i, what, dim)) = input
                && i as usize >= dim
            {
                return Err(ProgramError::Input {
                    index,
                    op: *op,
                    what,
                    dim,
                });
            }
        }
        if let Some(&r) = outputs.iter().find(|&&r| r as usize >= ops.len()) {
            return Err(ProgramError::Outputs(format!(
                "an output is register {r}, but the program writes {} registers",
                ops.len()
            )));
        }
        let code = lower::Code::lower(&ops, &outputs);
        Ok(Self { ops, outputs, code })
    }

    /// The operations.
    pub fn ops(&self) -> &[Op] {
        &self.ops
    }

    /// The registers it outputs.
    pub fn outputs(&self) -> &[Reg] {
        &self.outputs
    }

    /// Evaluates the program on state `x`, control `u` (empty for a terminal cost),
    /// horizon step `t` and parameters `p`, and writes its outputs into `out`.
    #[inline(always)]
    pub fn eval<R: Num>(&self, x: &[R], u: &[R], t: usize, p: &[Real], out: &mut [R]) {
        // The registers on the stack, sized to the program in steps, so that a small
        // program clears little (a program has at most as many as operations).
        let (io, emit) = ((x, u), |_, o, v| out[o] = v);
        match self.code.registers() {
            0..=16 => self.code.run(&mut [R::splat(0.0); 16], 1, io, t, p, emit),
            17..=64 => self.code.run(&mut [R::splat(0.0); 64], 1, io, t, p, emit),
            _ => self
                .code
                .run(&mut [R::splat(0.0); MAX_OPERATIONS], 1, io, t, p, emit),
        }
    }

    /// [`Program::eval`] on blocks of lanes side by side,
    /// each instruction once over all of them: block b's state is `x[b n ..]` and its
    /// control `u[b m ..]` (n, m the lengths per block); output o of block b goes to
    /// `emit(b, o, value)`. The registers live in a buffer of the thread's, grown once
    /// to the largest program, and are not cleared (each is written before it is read).
    #[inline(always)]
    pub fn eval_blocks(
        &self,
        blocks: usize,
        (x, u): (&[Lanes], &[Lanes]),
        t: usize,
        p: &[Real],
        emit: impl FnMut(usize, usize, Lanes),
    ) {
        let need = self.code.registers() * blocks;
        let mut registers = REGISTERS.take();
        if registers.len() < need {
            registers.resize(need, Lanes::ZERO);
        }
        self.code
            .run(&mut registers[..need], blocks, (x, u), t, p, emit);
        REGISTERS.set(registers);
    }
}

thread_local! {
    /// The registers of [`Program::eval_blocks`] on this thread.
    static REGISTERS: Cell<Vec<Lanes>> = const { Cell::new(Vec::new()) };
}

/// A model of three programs (see the module): the dynamics, the stage cost and an
/// optional terminal cost, with its control bounds and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    dynamics: Program,
    stage: Program,
    terminal: Option<Program>,
    bounds: ControlBounds,
    params: Vec<Real>,
    state_dim: usize,
}

impl Model {
    /// The model of these programs, checked against each other: the dynamics output a
    /// state, each cost one value, and a terminal cost reads no control.
    pub fn new(
        dynamics: Program,
        stage: Program,
        terminal: Option<Program>,
        bounds: ControlBounds,
        params: Vec<Real>,
    ) -> Result<Self, ProgramError> {
        let state_dim = dynamics.outputs.len();
        if state_dim == 0 {
            return Err(ProgramError::Outputs(
                "the dynamics output no state entry".into(),
            ));
        }
        let reads = |p: &Program, f: fn(&Op) -> Option<u32>| {
            p.ops
                .iter()
                .filter_map(f)
                .map(|i| i as usize + 1)
                .max()
                .unwrap_or(0)
        };
        let programs = [Some(&dynamics), Some(&stage), terminal.as_ref()];
        for program in programs.into_iter().flatten() {
            let n = reads(program, |op| match op {
                Op::State(i) => Some(*i),
                _ => None,
            });
            let m = reads(program, |op| match op {
                Op::Control(i) => Some(*i),
                _ => None,
            });
            let p = reads(program, |op| match op {
                Op::Param(i) => Some(*i),
                _ => None,
            });
            if n > state_dim || m > bounds.dim() || p > params.len() {
                return Err(ProgramError::Outputs(format!(
                    "a program reads {n} state entries, {m} controls and {p} parameters; \
                     the model has {state_dim}, {} and {}",
                    bounds.dim(),
                    params.len()
                )));
            }
        }
        for (what, program) in [
            ("stage cost", Some(&stage)),
            ("terminal cost", terminal.as_ref()),
        ] {
            if let Some(program) = program
                && program.outputs.len() != 1
            {
                return Err(ProgramError::Outputs(format!(
                    "the {what} outputs {} values, not one",
                    program.outputs.len()
                )));
            }
        }
        if terminal.as_ref().is_some_and(|t| {
            t.ops
                .iter()
                .any(|op| matches!(op, Op::Control(_) | Op::Step))
        }) {
            return Err(ProgramError::Outputs(
                "the terminal cost reads a control or the step: it sees the last state alone"
                    .into(),
            ));
        }
        Ok(Self {
            dynamics,
            stage,
            terminal,
            bounds,
            params,
            state_dim,
        })
    }

    /// The dynamics program.
    pub fn dynamics_program(&self) -> &Program {
        &self.dynamics
    }

    /// The stage-cost program.
    pub fn stage_program(&self) -> &Program {
        &self.stage
    }

    /// The terminal-cost program, if any.
    pub fn terminal_program(&self) -> Option<&Program> {
        self.terminal.as_ref()
    }

    /// The parameters' values.
    pub fn params(&self) -> &[Real] {
        &self.params
    }

    /// The parameters, e.g. to move a goal between steps (the planner's
    /// [`crate::Mppi::cost_mut`] and [`crate::Mppi::dynamics_mut`] reach them).
    pub fn params_mut(&mut self) -> &mut [Real] {
        &mut self.params
    }
}

impl Dynamics for Model {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn control_dim(&self) -> usize {
        self.bounds.dim()
    }
    fn control_bounds(&self) -> ControlBounds {
        self.bounds.clone()
    }
    #[inline(always)]
    fn step<R: Num>(&self, state: &[R], control: &[R], t: usize, next: &mut [R]) {
        self.dynamics.eval(state, control, t, &self.params, next);
    }
    fn blocks_together(&self) -> usize {
        BLOCKS_TOGETHER
    }
    #[inline(always)]
    fn step_blocks(&self, state: &[Lanes], control: &[Lanes], t: usize, next: &mut [Lanes]) {
        let (n, blocks) = (self.state_dim, state.len() / self.state_dim);
        let emit = |b, o, v| next[b * n + o] = v;
        self.dynamics
            .eval_blocks(blocks, (state, control), t, &self.params, emit);
    }
}

impl Cost for Model {
    #[inline(always)]
    fn stage<R: Num>(&self, next: &[R], control: &[R], t: usize) -> Stage<R> {
        let mut cost = [R::splat(0.0)];
        self.stage.eval(next, control, t, &self.params, &mut cost);
        Stage::new(cost[0])
    }
    #[inline(always)]
    fn terminal<R: Num>(&self, last: &[R]) -> R {
        let mut cost = [R::splat(0.0)];
        if let Some(t) = &self.terminal {
            t.eval(last, &[], 0, &self.params, &mut cost);
        }
        cost[0]
    }
    #[inline(always)]
    fn stage_blocks(
        &self,
        next: &[Lanes],
        control: &[Lanes],
        t: usize,
        costs: &mut [Lanes],
        _collided: &mut [Mask],
    ) {
        let blocks = costs.len();
        let emit = |b: usize, _, v| costs[b] += v;
        self.stage
            .eval_blocks(blocks, (next, control), t, &self.params, emit);
    }
    #[inline(always)]
    fn terminal_blocks(&self, last: &[Lanes], costs: &mut [Lanes]) {
        match &self.terminal {
            Some(t) => {
                let blocks = costs.len();
                let emit = |b: usize, _, v| costs[b] = v;
                t.eval_blocks(blocks, (last, &[]), 0, &self.params, emit)
            }
            None => costs.fill(Lanes::ZERO),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Lanes;

    /// Every operation once, on inputs that reach both sides of each comparison.
    fn every_op() -> Program {
        use Op::*;
        let ops = vec![
            State(0),         // 0
            State(1),         // 1
            Control(0),       // 2
            Param(0),         // 3
            Step,             // 4
            Const(0.5),       // 5
            Add(0, 1),        // 6
            Sub(0, 1),        // 7
            Mul(0, 2),        // 8
            Div(0, 5),        // 9
            MulAdd(0, 1, 2),  // 10
            Neg(0),           // 11
            Abs(7),           // 12
            Sqrt(12),         // 13
            Floor(0),         // 14
            Sin(0),           // 15
            Cos(1),           // 16
            Min(0, 1),        // 17
            Max(0, 1),        // 18
            Lt(0, 1),         // 19
            Le(0, 1),         // 20
            Gt(0, 1),         // 21
            Ge(0, 1),         // 22
            And(19, 21),      // 23
            Or(19, 21),       // 24
            Not(19),          // 25
            Select(19, 3, 4), // 26
            Tan(0),           // 27
            Exp(0),           // 28
            Ln(12),           // 29
            Tanh(1),          // 30
            Atan2(0, 1),      // 31
        ];
        let outputs = (6..ops.len() as Reg).collect();
        Program::new(ops, outputs, (2, 1, 1)).unwrap()
    }

    #[test]
    fn lanes_give_each_lane_what_one_sample_gives() {
        let program = every_op();
        let n = program.outputs().len();
        let x = [
            Lanes::from_fn(|l| l as Real * 0.37 - 2.0),
            Lanes::from_fn(|l| 1.0 - l as Real * 0.21),
        ];
        let u = [Lanes::from_fn(|l| (l as Real).sin())];
        let mut lanes = vec![Lanes::ZERO; n];
        program.eval(&x, &u, 3, &[0.25], &mut lanes);
        for l in 0..crate::LANES {
            let mut one = vec![0.0; n];
            program.eval(&[x[0][l], x[1][l]], &[u[0][l]], 3, &[0.25], &mut one);
            for (j, v) in one.iter().enumerate() {
                assert_eq!(v.to_bits(), lanes[j][l].to_bits(), "output {j}, lane {l}");
            }
        }
    }

    #[test]
    fn the_operations_compute_what_they_say() {
        let mut out = vec![0.0; every_op().outputs().len()];
        every_op().eval(&[-1.5, 2.0], &[3.0], 7, &[0.25], &mut out);
        let want = [
            0.5,
            -3.5,
            -4.5,
            -3.0,
            (-1.5f32).mul_add(2.0, 3.0),
            1.5,
            3.5,
            3.5f32.sqrt(),
            -2.0,
            crate::fastmath::sin_cos(-1.5).0,
            crate::fastmath::sin_cos(2.0).1,
            -1.5,
            2.0,
            1.0,
            1.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            0.25,
            crate::fastmath::sin_cos(-1.5).0 / crate::fastmath::sin_cos(-1.5).1,
            crate::fastmath::exp(-1.5),
            crate::fastmath::ln(3.5),
            crate::fastmath::tanh(2.0),
            crate::fastmath::atan2(-1.5, 2.0),
        ];
        assert_eq!(out, want);
    }

    #[test]
    fn constant_operands_fold_or_ride_along_with_the_same_bits() {
        let program = every_op();
        let n = program.outputs().len();
        let mut want = vec![0.0; n];
        program.eval(&[-1.5, 2.0], &[3.0], 7, &[0.25], &mut want);
        // The inputs as constants: some operations fold, others carry a constant.
        for constants in [
            vec![(0, -1.5)],
            vec![(1, 2.0)],
            vec![(0, -1.5), (1, 2.0), (2, 3.0)],
        ] {
            let mut ops = program.ops().to_vec();
            for &(i, value) in &constants {
                ops[i] = Op::Const(value);
            }
            let folded = Program::new(ops, program.outputs().to_vec(), (2, 1, 1)).unwrap();
            let mut got = vec![0.0; n];
            folded.eval(&[-1.5, 2.0], &[3.0], 7, &[0.25], &mut got);
            let bits = |v: &[Real]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "{constants:?}");
        }
    }

    #[test]
    fn blocks_side_by_side_give_each_block_what_it_gives_alone() {
        let program = every_op();
        let k = program.outputs().len();
        for blocks in 1..=BLOCKS_TOGETHER {
            let x: Vec<Lanes> = (0..2 * blocks)
                .map(|i| Lanes::from_fn(|l| (i * 16 + l) as Real * 0.37 - 9.0))
                .collect();
            let u: Vec<Lanes> = (0..blocks).map(|b| Lanes::splat(b as Real - 1.5)).collect();
            let mut together = vec![Lanes::ZERO; blocks * k];
            program.eval_blocks(blocks, (&x, &u), 3, &[0.25], |b, o, v| {
                together[b * k + o] = v
            });
            for b in 0..blocks {
                let mut alone = vec![Lanes::ZERO; k];
                program.eval(&x[2 * b..2 * b + 2], &u[b..b + 1], 3, &[0.25], &mut alone);
                for (o, (one, all)) in alone.iter().zip(&together[b * k..]).enumerate() {
                    let bits = |v: &Lanes| v.0.map(Real::to_bits);
                    assert_eq!(
                        bits(one),
                        bits(all),
                        "{blocks} blocks: block {b}, output {o}"
                    );
                }
            }
        }
    }

    #[test]
    fn registers_are_reused_and_unread_results_dropped() {
        // x ← sin(x) · 0.5 + u, 200 times, beside a result nobody reads.
        let mut ops = vec![Op::State(0), Op::Control(0), Op::Const(0.5), Op::Exp(0)];
        for _ in 0..200 {
            let x = ops.len() as Reg - 1;
            ops.extend([Op::Sin(x), Op::MulAdd(x + 1, 2, 1)]);
        }
        let last = ops.len() as Reg - 1;
        let program = Program::new(ops.clone(), vec![last], (1, 1, 0)).unwrap();
        assert!(
            program.code.registers() <= 3,
            "{} registers",
            program.code.registers()
        );
        let mut x: Real = 0.3;
        for _ in 0..200 {
            x = (x.sin_cos().0).mul_add(0.5, -0.7);
        }
        let mut out = [0.0];
        program.eval(&[0.3], &[-0.7], 0, &[], &mut out);
        assert_eq!(out[0].to_bits(), x.to_bits());
    }

    #[test]
    fn inputs_read_after_instructions_reach_their_registers() {
        // sin x + u, the control read after the sine.
        let ops = vec![Op::State(0), Op::Sin(0), Op::Control(0), Op::Add(1, 2)];
        let program = Program::new(ops, vec![3], (1, 1, 0)).unwrap();
        let mut out = [0.0];
        program.eval(&[0.5], &[2.0], 0, &[], &mut out);
        assert_eq!(out[0], crate::fastmath::sin_cos(0.5).0 + 2.0);
    }

    #[test]
    fn bad_programs_are_refused_naming_what_is_wrong() {
        let dims = (1, 1, 0);
        let err = |ops, outputs| Program::new(ops, outputs, dims).unwrap_err().to_string();
        assert!(err(vec![Op::Add(0, 0)], vec![0]).contains("reads register 0"));
        assert!(err(vec![Op::State(1)], vec![0]).contains("beyond the 1 state entries"));
        assert!(err(vec![Op::Param(0)], vec![0]).contains("parameters"));
        assert!(err(vec![Op::Const(Real::NAN)], vec![0]).contains("must be finite"));
        assert!(err(vec![Op::State(0)], vec![1]).contains("output is register 1"));
        let big = vec![Op::Const(1.0); MAX_OPERATIONS + 1];
        assert!(err(big, vec![0]).contains("more than"));
        let line = Program::new(vec![Op::State(0)], vec![0, 0], dims).unwrap();
        let bounds = ControlBounds::new(&[(-1.0, 1.0)]);
        let stage_of_two = Model::new(line.clone(), line.clone(), None, bounds.clone(), vec![]);
        assert!(
            stage_of_two
                .unwrap_err()
                .to_string()
                .contains("outputs 2 values")
        );
    }
}
