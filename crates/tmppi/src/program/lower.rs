//! A program lowered for evaluation: an operation whose operands are all constants is
//! folded into a constant, a constant operand is carried by the instruction that reads
//! it (`a · k`, `min(a, k)`, …), the inputs are copied into their registers once, and
//! every other operation is one instruction over registers. Folding runs the same
//! instruction on one sample, whose bits every lane shares, so a lowered program
//! computes what its operations say, bit for bit.

use super::{Op, Reg};
use crate::{Num, Real};

/// What an instruction computes; `C` variants take their constant from [`Instr::k`],
/// `R` ones with the constant on the left.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Splat,
    Step,
    Param,
    Add,
    AddC,
    Sub,
    SubC,
    RSubC,
    Mul,
    MulC,
    Div,
    DivC,
    RDivC,
    MulAdd,
    Neg,
    Abs,
    Sqrt,
    Floor,
    Sin,
    Cos,
    Tan,
    Exp,
    Ln,
    Tanh,
    Atan2,
    Min,
    MinC,
    RMinC,
    Max,
    MaxC,
    RMaxC,
    Lt,
    LtC,
    Le,
    LeC,
    Gt,
    GtC,
    Ge,
    GeC,
    And,
    Or,
    Not,
    Select,
}

/// One instruction: register `dst` ← `kind` of registers `a`, `b`, `c` and the
/// constant `k` (a parameter's index in `a`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Instr {
    kind: Kind,
    dst: u16,
    a: u16,
    b: u16,
    c: u16,
    k: Real,
}

/// Where an input goes: register i holds input `inputs[i]`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Input {
    State(usize),
    Control(usize),
}

/// A value at lowering time: a register, or a constant known already.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Val {
    Reg(u16),
    Const(Real),
}

/// A lowered program (see the module).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Code {
    inputs: Vec<Input>,
    instrs: Vec<Instr>,
    outputs: Vec<Val>,
    registers: usize,
    /// The register each constant was splat into, if one was (by its bits).
    splats: Vec<(u32, u16)>,
}

impl Code {
    /// The lowered form of a validated program.
    pub(super) fn lower(ops: &[Op], outputs: &[Reg]) -> Self {
        let mut code = Code {
            inputs: Vec::new(),
            instrs: Vec::new(),
            outputs: Vec::new(),
            registers: 0,
            splats: Vec::new(),
        };
        let mut vals: Vec<Val> = Vec::with_capacity(ops.len());
        for op in ops {
            let v = code.lower_op(op, &vals);
            vals.push(v);
        }
        code.outputs = outputs.iter().map(|&r| vals[r as usize]).collect();
        code
    }

    fn register(&mut self) -> u16 {
        self.registers += 1;
        (self.registers - 1) as u16
    }

    /// The value of `v` in a register (a constant splat into one, once per program:
    /// so a program never needs more registers than it has operations).
    fn in_register(&mut self, v: Val) -> u16 {
        match v {
            Val::Reg(r) => r,
            Val::Const(k) => match self.splats.iter().find(|s| s.0 == k.to_bits()) {
                Some(&(_, r)) => r,
                None => {
                    let r = self.emit(Kind::Splat, [0; 3], k);
                    self.splats.push((k.to_bits(), r));
                    r
                }
            },
        }
    }

    fn emit(&mut self, kind: Kind, [a, b, c]: [u16; 3], k: Real) -> u16 {
        let dst = self.register();
        self.instrs.push(Instr {
            kind,
            dst,
            a,
            b,
            c,
            k,
        });
        dst
    }

    fn lower_op(&mut self, op: &Op, vals: &[Val]) -> Val {
        let v = |r: Reg| vals[r as usize];
        let input = |code: &mut Self, input| {
            code.inputs.push(input);
            Val::Reg(code.register())
        };
        // A binary operation: both constant folds, one constant rides along.
        let binary = |code: &mut Self, a: Reg, b: Reg, plain: Kind, right: Kind, left: Kind| match (
            v(a),
            v(b),
        ) {
            (Val::Const(x), Val::Const(y)) => Val::Const(fold(plain, [x, y, 0.0], 0.0)),
            (Val::Reg(x), Val::Const(k)) => Val::Reg(code.emit(right, [x, 0, 0], k)),
            (Val::Const(k), Val::Reg(y)) => Val::Reg(code.emit(left, [y, 0, 0], k)),
            (Val::Reg(x), Val::Reg(y)) => Val::Reg(code.emit(plain, [x, y, 0], 0.0)),
        };
        let unary = |code: &mut Self, a: Reg, kind: Kind| match v(a) {
            Val::Const(x) => Val::Const(fold(kind, [x, 0.0, 0.0], 0.0)),
            Val::Reg(x) => Val::Reg(code.emit(kind, [x, 0, 0], 0.0)),
        };
        // The rest: in registers, or folded when every operand is a constant.
        let general = |code: &mut Self, kind: Kind, operands: &[Reg]| {
            let consts: Vec<Real> = operands
                .iter()
                .filter_map(|&r| match v(r) {
                    Val::Const(k) => Some(k),
                    Val::Reg(_) => None,
                })
                .collect();
            if consts.len() == operands.len() {
                let mut args = [0.0; 3];
                args[..consts.len()].copy_from_slice(&consts);
                return Val::Const(fold(kind, args, 0.0));
            }
            let mut regs = [0u16; 3];
            for (slot, &r) in regs.iter_mut().zip(operands) {
                *slot = code.in_register(v(r));
            }
            Val::Reg(code.emit(kind, regs, 0.0))
        };
        use Kind as K;
        match *op {
            Op::Const(k) => Val::Const(k),
            Op::State(i) => input(self, Input::State(i as usize)),
            Op::Control(i) => input(self, Input::Control(i as usize)),
            Op::Param(i) => Val::Reg(self.emit(K::Param, [i as u16, 0, 0], 0.0)),
            Op::Step => Val::Reg(self.emit(K::Step, [0; 3], 0.0)),
            Op::Add(a, b) => binary(self, a, b, K::Add, K::AddC, K::AddC),
            Op::Sub(a, b) => binary(self, a, b, K::Sub, K::SubC, K::RSubC),
            Op::Mul(a, b) => binary(self, a, b, K::Mul, K::MulC, K::MulC),
            Op::Div(a, b) => binary(self, a, b, K::Div, K::DivC, K::RDivC),
            // (The order of min and max matters where a is NaN.)
            Op::Min(a, b) => binary(self, a, b, K::Min, K::MinC, K::RMinC),
            Op::Max(a, b) => binary(self, a, b, K::Max, K::MaxC, K::RMaxC),
            // k < a is a > k, and so on.
            Op::Lt(a, b) => binary(self, a, b, K::Lt, K::LtC, K::GtC),
            Op::Le(a, b) => binary(self, a, b, K::Le, K::LeC, K::GeC),
            Op::Gt(a, b) => binary(self, a, b, K::Gt, K::GtC, K::LtC),
            Op::Ge(a, b) => binary(self, a, b, K::Ge, K::GeC, K::LeC),
            Op::Neg(a) => unary(self, a, K::Neg),
            Op::Abs(a) => unary(self, a, K::Abs),
            Op::Sqrt(a) => unary(self, a, K::Sqrt),
            Op::Floor(a) => unary(self, a, K::Floor),
            Op::Sin(a) => unary(self, a, K::Sin),
            Op::Cos(a) => unary(self, a, K::Cos),
            Op::Tan(a) => unary(self, a, K::Tan),
            Op::Exp(a) => unary(self, a, K::Exp),
            Op::Ln(a) => unary(self, a, K::Ln),
            Op::Tanh(a) => unary(self, a, K::Tanh),
            Op::Atan2(a, b) => general(self, K::Atan2, &[a, b]),
            Op::Not(a) => unary(self, a, K::Not),
            Op::And(a, b) => general(self, K::And, &[a, b]),
            Op::Or(a, b) => general(self, K::Or, &[a, b]),
            Op::MulAdd(a, b, c) => general(self, K::MulAdd, &[a, b, c]),
            Op::Select(c, yes, no) => general(self, K::Select, &[c, yes, no]),
        }
    }

    /// Registers the evaluation needs.
    pub(super) fn registers(&self) -> usize {
        self.registers
    }

    /// Evaluates into `r` (N ≥ [`Code::registers`], a power of two) and writes the
    /// outputs.
    #[inline(always)]
    pub(super) fn run<R: Num, const N: usize>(
        &self,
        r: &mut [R; N],
        x: &[R],
        u: &[R],
        t: usize,
        p: &[Real],
        out: &mut [R],
    ) {
        for (slot, input) in r.iter_mut().zip(&self.inputs) {
            *slot = match *input {
                Input::State(i) => x[i],
                Input::Control(i) => u[i],
            };
        }
        for ins in &self.instrs {
            exec::<R, N>(ins, r, t, p);
        }
        for (o, v) in out.iter_mut().zip(&self.outputs) {
            *o = match *v {
                Val::Reg(k) => r[k as usize],
                Val::Const(k) => R::splat(k),
            };
        }
    }
}

/// `kind` of constant operands, computed as the instruction computes it on one sample.
fn fold(kind: Kind, args: [Real; 3], k: Real) -> Real {
    let mut r = [args[0], args[1], args[2], 0.0];
    let ins = Instr {
        kind,
        dst: 3,
        a: 0,
        b: 1,
        c: 2,
        k,
    };
    exec::<Real, 4>(&ins, &mut r, 0, &[]);
    r[3]
}

/// One instruction (see [`Kind`]; comparisons and logic give 1.0 or 0.0, false is 0
/// alone). The registers are N, a power of two above every register a validated
/// program names, so the masks below change no index and spare the bounds checks.
#[inline(always)]
fn exec<R: Num, const N: usize>(ins: &Instr, r: &mut [R; N], t: usize, p: &[Real]) {
    let flag = |b: R::Mask| R::select(b, 1.0, 0.0);
    let is_zero = |a: R| a.ge(0.0) & a.le(0.0);
    let mask = |i: u16| i as usize & (N - 1);
    let (a, b, c, k) = (mask(ins.a), mask(ins.b), mask(ins.c), ins.k);
    let value = match ins.kind {
        Kind::Splat => R::splat(k),
        Kind::Step => R::splat(t as Real),
        Kind::Param => R::splat(p[ins.a as usize]),
        Kind::Add => r[a] + r[b],
        Kind::AddC => r[a] + k,
        Kind::Sub => r[a] - r[b],
        Kind::SubC => r[a] - k,
        Kind::RSubC => R::splat(k) - r[a],
        Kind::Mul => r[a] * r[b],
        Kind::MulC => r[a] * k,
        Kind::Div => r[a] / r[b],
        Kind::DivC => r[a] / k,
        Kind::RDivC => R::splat(k) / r[a],
        Kind::MulAdd => r[a].mul_add(r[b], r[c]),
        Kind::Neg => -r[a],
        Kind::Abs => r[a].abs(),
        Kind::Sqrt => r[a].sqrt(),
        Kind::Floor => r[a].floor(),
        Kind::Sin => r[a].sin(),
        Kind::Cos => r[a].cos(),
        Kind::Tan => r[a].tan(),
        Kind::Exp => r[a].exp(),
        Kind::Ln => r[a].ln(),
        Kind::Tanh => r[a].tanh(),
        Kind::Atan2 => r[a].atan2(r[b]),
        Kind::Min => r[a].min(r[b]),
        Kind::MinC => r[a].min(k),
        Kind::RMinC => R::splat(k).min(r[a]),
        Kind::Max => r[a].max(r[b]),
        Kind::MaxC => r[a].max(k),
        Kind::RMaxC => R::splat(k).max(r[a]),
        Kind::Lt => flag(r[a].lt(r[b])),
        Kind::LtC => flag(r[a].lt(k)),
        Kind::Le => flag(r[a].le(r[b])),
        Kind::LeC => flag(r[a].le(k)),
        Kind::Gt => flag(r[a].gt(r[b])),
        Kind::GtC => flag(r[a].gt(k)),
        Kind::Ge => flag(r[a].ge(r[b])),
        Kind::GeC => flag(r[a].ge(k)),
        Kind::And => flag(!is_zero(r[a]) & !is_zero(r[b])),
        Kind::Or => flag(!is_zero(r[a]) | !is_zero(r[b])),
        Kind::Not => flag(is_zero(r[a])),
        Kind::Select => R::select(!is_zero(r[a]), r[b], r[c]),
    };
    r[mask(ins.dst)] = value;
}
