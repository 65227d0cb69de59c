//! A program lowered for evaluation: an operation whose operands are all constants is
//! folded into a constant, a constant operand is carried by the instruction that reads
//! it (`a · k`, `min(a, k)`, …), the inputs are copied into their registers once, and
//! every other operation is one instruction over registers. Folding runs the same
//! instruction on one sample, whose bits every lane shares, so a lowered program
//! computes what its operations say, bit for bit.

use std::cell::Cell;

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

impl Kind {
    /// How many registers it reads (a, then b, then c).
    fn arity(self) -> usize {
        use Kind as K;
        match self {
            K::Splat | K::Step | K::Param => 0,
            K::Add | K::Sub | K::Mul | K::Div | K::Atan2 | K::Min | K::Max => 2,
            K::Lt | K::Le | K::Gt | K::Ge | K::And | K::Or => 2,
            K::MulAdd | K::Select => 3,
            _ => 1,
        }
    }
}

impl Instr {
    /// The registers it reads.
    fn operands(&self) -> impl Iterator<Item = u16> {
        [self.a, self.b, self.c].into_iter().take(self.kind.arity())
    }
}

/// An input of the program, copied into its register before the instructions run.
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
    /// Each input and its register.
    inputs: Vec<(Input, u16)>,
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
        code.reuse_registers();
        code
    }

    /// Drops the instructions whose results are never read and gives each result a
    /// register that an earlier one no longer needs, the lowest free, so that the
    /// registers a program touches stay few (and in the core's first cache) however
    /// long it is. A register is freed after the instruction that reads it last; the
    /// instruction may write it again, since each lane of an operand is read before the
    /// same lane of the result is written.
    fn reuse_registers(&mut self) {
        let mut live = vec![false; self.registers];
        for v in &self.outputs {
            if let Val::Reg(r) = *v {
                live[r as usize] = true;
            }
        }
        for ins in self.instrs.iter().rev() {
            if live[ins.dst as usize] {
                for r in ins.operands() {
                    live[r as usize] = true;
                }
            }
        }
        self.instrs.retain(|ins| live[ins.dst as usize]);
        self.inputs.retain(|&(_, r)| live[r as usize]);
        let end = self.instrs.len();
        let mut last_use = vec![0; self.registers];
        for (i, ins) in self.instrs.iter().enumerate() {
            for r in ins.operands() {
                last_use[r as usize] = i;
            }
        }
        for v in &self.outputs {
            if let Val::Reg(r) = *v {
                last_use[r as usize] = end;
            }
        }
        let mut free = std::collections::BTreeSet::new();
        let mut renamed = vec![0u16; self.registers];
        let mut registers = 0;
        let mut take = |free: &mut std::collections::BTreeSet<u16>| {
            free.pop_first().unwrap_or_else(|| {
                registers += 1;
                registers - 1
            })
        };
        for (_, r) in &mut self.inputs {
            let new = take(&mut free);
            renamed[*r as usize] = new;
            *r = new;
        }
        for (i, ins) in self.instrs.iter_mut().enumerate() {
            let count = ins.kind.arity();
            for slot in [&mut ins.a, &mut ins.b, &mut ins.c].into_iter().take(count) {
                let old = *slot;
                *slot = renamed[old as usize];
                if last_use[old as usize] == i {
                    free.insert(*slot);
                }
            }
            renamed[ins.dst as usize] = take(&mut free);
            ins.dst = renamed[ins.dst as usize];
        }
        for v in &mut self.outputs {
            if let Val::Reg(r) = v {
                *r = renamed[*r as usize];
            }
        }
        self.registers = registers as usize;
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
            let r = code.register();
            code.inputs.push((input, r));
            Val::Reg(r)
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

    /// Evaluates `blocks` inputs side by side in `r` (at least
    /// [`Code::registers`] × `blocks` values, register i of input b at `r[i blocks + b]`)
    /// and hands each output to `emit(b, o, value)` (input b's output o): input b's
    /// state is `x[b n ..]` and its control `u[b m ..]`, for n and m the lengths per
    /// input.
    #[inline(always)]
    pub(super) fn run<R: Num>(
        &self,
        r: &mut [R],
        blocks: usize,
        (x, u): (&[R], &[R]),
        t: usize,
        p: &[Real],
        mut emit: impl FnMut(usize, usize, R),
    ) {
        let (n, m) = (x.len() / blocks, u.len() / blocks);
        for &(input, i) in &self.inputs {
            let slot = &mut r[i as usize * blocks..(i as usize + 1) * blocks];
            let (from, dim, e) = match input {
                Input::State(e) => (x, n, e),
                Input::Control(e) => (u, m, e),
            };
            for (value, block) in slot.iter_mut().zip(from.chunks_exact(dim)) {
                *value = block[e];
            }
        }
        let r = Cell::from_mut(r).as_slice_of_cells();
        for ins in &self.instrs {
            exec(ins, r, blocks, t, p);
        }
        for (o, v) in self.outputs.iter().enumerate() {
            for b in 0..blocks {
                let value = match *v {
                    Val::Reg(i) => r[i as usize * blocks + b].get(),
                    Val::Const(c) => R::splat(c),
                };
                emit(b, o, value);
            }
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
    exec::<Real>(
        &ins,
        Cell::from_mut(&mut r[..]).as_slice_of_cells(),
        1,
        0,
        &[],
    );
    r[3]
}

/// `d[i] = f(a[i])` for each of the blocks.
#[inline(always)]
fn unary<R: Copy>(d: &[Cell<R>], a: &[Cell<R>], f: impl Fn(R) -> R) {
    for (d, a) in d.iter().zip(a) {
        d.set(f(a.get()));
    }
}

/// `d[i] = f(a[i], b[i])` for each of the blocks.
#[inline(always)]
fn binary<R: Copy>(d: &[Cell<R>], a: &[Cell<R>], b: &[Cell<R>], f: impl Fn(R, R) -> R) {
    for ((d, a), b) in d.iter().zip(a).zip(b) {
        d.set(f(a.get(), b.get()));
    }
}

/// One instruction (see [`Kind`]; comparisons and logic give 1.0 or 0.0, false is 0
/// alone) on `blocks` inputs side by side, register i of input b at `r[i blocks + b]`;
/// the dispatch is paid once for all the blocks. The register it writes may be one it
/// reads: each input's operands are read before its result is written.
#[inline(always)]
fn exec<R: Num>(ins: &Instr, r: &[Cell<R>], blocks: usize, t: usize, p: &[Real]) {
    let flag = |b: R::Mask| R::select(b, 1.0, 0.0);
    let is_zero = |a: R| a.ge(0.0) & a.le(0.0);
    let reg = |i: u16| &r[i as usize * blocks..(i as usize + 1) * blocks];
    let d = reg(ins.dst);
    let k = ins.k;
    macro_rules! un {
        ($f:expr) => {
            unary(d, reg(ins.a), $f)
        };
    }
    macro_rules! bin {
        ($f:expr) => {
            binary(d, reg(ins.a), reg(ins.b), $f)
        };
    }
    match ins.kind {
        Kind::Splat => d.iter().for_each(|d| d.set(R::splat(k))),
        Kind::Step => d.iter().for_each(|d| d.set(R::splat(t as Real))),
        Kind::Param => d.iter().for_each(|d| d.set(R::splat(p[ins.a as usize]))),
        Kind::Add => bin!(|a, b| a + b),
        Kind::AddC => un!(|a| a + k),
        Kind::Sub => bin!(|a, b| a - b),
        Kind::SubC => un!(|a| a - k),
        Kind::RSubC => un!(|a| R::splat(k) - a),
        Kind::Mul => bin!(|a, b| a * b),
        Kind::MulC => un!(|a| a * k),
        Kind::Div => bin!(|a, b| a / b),
        Kind::DivC => un!(|a| a / k),
        Kind::RDivC => un!(|a| R::splat(k) / a),
        Kind::MulAdd => {
            let (a, b, c) = (reg(ins.a), reg(ins.b), reg(ins.c));
            for (((d, a), b), c) in d.iter().zip(a).zip(b).zip(c) {
                d.set(a.get().mul_add(b.get(), c.get()));
            }
        }
        Kind::Neg => un!(|a: R| -a),
        Kind::Abs => un!(|a: R| a.abs()),
        Kind::Sqrt => un!(|a: R| a.sqrt()),
        Kind::Floor => un!(|a: R| a.floor()),
        Kind::Sin => un!(|a: R| a.sin()),
        Kind::Cos => un!(|a: R| a.cos()),
        Kind::Tan => un!(|a: R| a.tan()),
        Kind::Exp => un!(|a: R| a.exp()),
        Kind::Ln => un!(|a: R| a.ln()),
        Kind::Tanh => un!(|a: R| a.tanh()),
        Kind::Atan2 => bin!(|a: R, b| a.atan2(b)),
        Kind::Min => bin!(|a: R, b| a.min(b)),
        Kind::MinC => un!(|a: R| a.min(k)),
        Kind::RMinC => un!(|a| R::splat(k).min(a)),
        Kind::Max => bin!(|a: R, b| a.max(b)),
        Kind::MaxC => un!(|a: R| a.max(k)),
        Kind::RMaxC => un!(|a| R::splat(k).max(a)),
        Kind::Lt => bin!(|a: R, b| flag(a.lt(b))),
        Kind::LtC => un!(|a: R| flag(a.lt(k))),
        Kind::Le => bin!(|a: R, b| flag(a.le(b))),
        Kind::LeC => un!(|a: R| flag(a.le(k))),
        Kind::Gt => bin!(|a: R, b| flag(a.gt(b))),
        Kind::GtC => un!(|a: R| flag(a.gt(k))),
        Kind::Ge => bin!(|a: R, b| flag(a.ge(b))),
        Kind::GeC => un!(|a: R| flag(a.ge(k))),
        Kind::And => bin!(|a, b| flag(!is_zero(a) & !is_zero(b))),
        Kind::Or => bin!(|a, b| flag(!is_zero(a) | !is_zero(b))),
        Kind::Not => un!(|a| flag(is_zero(a))),
        Kind::Select => {
            let (c, yes, no) = (reg(ins.a), reg(ins.b), reg(ins.c));
            for (((d, c), yes), no) in d.iter().zip(c).zip(yes).zip(no) {
                d.set(R::select(!is_zero(c.get()), yes.get(), no.get()));
            }
        }
    }
}
