//! The flat register tape that a compiled expression runs on, and its forward-mode gradient.
//!
//! Owns: lowering a graph (topological node list) to instructions with constant operands folded
//! into immediates, register allocation by last use, and the two interpreters: values only, and
//! values with tangents (exact forward-mode derivatives). Registers `0..n_vars` hold the variables.
//! Evaluation takes `&self` and uses a stack buffer when the registers fit, so a call allocates
//! nothing for typical expressions. It must not parse or simplify.

use super::functions::{pow, small_int_exponent, Func1, Func2};
use super::graph::Node;

/// Where a value lives: a register, or a constant known at compile time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Operand {
    Reg(u32),
    Imm(f64),
}

/// One instruction: `d` is the destination register, `a`, `b`, `t`, `f` source registers, `c` and
/// `n` immediates. Every instruction reads all its sources before it writes `d`, so `d` may reuse a
/// source's register.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Instr {
    Const {
        d: u32,
        c: f64,
    },
    Neg {
        d: u32,
        a: u32,
    },
    Add {
        d: u32,
        a: u32,
        b: u32,
    },
    Sub {
        d: u32,
        a: u32,
        b: u32,
    },
    Mul {
        d: u32,
        a: u32,
        b: u32,
    },
    Div {
        d: u32,
        a: u32,
        b: u32,
    },
    /// `a + c` (also `a - c`, as `a + (-c)`, which IEEE arithmetic makes identical).
    AddC {
        d: u32,
        a: u32,
        c: f64,
    },
    MulC {
        d: u32,
        a: u32,
        c: f64,
    },
    /// `c - a`.
    RSubC {
        d: u32,
        a: u32,
        c: f64,
    },
    /// `a / c`.
    DivC {
        d: u32,
        a: u32,
        c: f64,
    },
    /// `c / a`.
    RDivC {
        d: u32,
        a: u32,
        c: f64,
    },
    Square {
        d: u32,
        a: u32,
    },
    PowI {
        d: u32,
        a: u32,
        n: i32,
    },
    /// `a ^ c` for a constant `c` that is not a small integer.
    PowC {
        d: u32,
        a: u32,
        c: f64,
    },
    /// `c ^ a`.
    RPowC {
        d: u32,
        a: u32,
        c: f64,
    },
    Pow {
        d: u32,
        a: u32,
        b: u32,
    },
    Call1 {
        d: u32,
        f: Func1,
        a: u32,
    },
    Call2 {
        d: u32,
        f: Func2,
        a: u32,
        b: u32,
    },
    /// `if a <= b { t } else { f }`.
    IfLe {
        d: u32,
        a: u32,
        b: u32,
        t: u32,
        f: u32,
    },
}

/// A lowered expression.
#[derive(Clone, Debug)]
pub(crate) struct Tape {
    instrs: Vec<Instr>,
    n_vars: usize,
    n_regs: usize,
    result: Operand,
}

/// Hands out registers above the variables, reusing those whose value is no longer needed.
struct Registers {
    n_vars: u32,
    next: u32,
    free: Vec<u32>,
}

impl Registers {
    fn take(&mut self) -> u32 {
        self.free.pop().unwrap_or_else(|| {
            self.next += 1;
            self.next - 1
        })
    }

    fn release(&mut self, r: u32) {
        if r >= self.n_vars && !self.free.contains(&r) {
            self.free.push(r);
        }
    }
}

/// The state of `Tape::lower` between instructions.
struct Lowering {
    regs: Registers,
    instrs: Vec<Instr>,
    /// Registers loaded with a constant for the instruction being built, released after it.
    scratch: Vec<u32>,
}

impl Lowering {
    /// The register holding `op`, loading a constant into a fresh register when needed.
    fn reg(&mut self, op: Operand) -> u32 {
        match op {
            Operand::Reg(r) => r,
            Operand::Imm(c) => {
                let r = self.regs.take();
                self.instrs.push(Instr::Const { d: r, c });
                self.scratch.push(r);
                r
            }
        }
    }
}

impl Instr {
    /// The same instruction writing to register `to`.
    fn with_dest(mut self, to: u32) -> Instr {
        match &mut self {
            Instr::Const { d, .. }
            | Instr::Neg { d, .. }
            | Instr::Add { d, .. }
            | Instr::Sub { d, .. }
            | Instr::Mul { d, .. }
            | Instr::Div { d, .. }
            | Instr::AddC { d, .. }
            | Instr::MulC { d, .. }
            | Instr::RSubC { d, .. }
            | Instr::DivC { d, .. }
            | Instr::RDivC { d, .. }
            | Instr::Square { d, .. }
            | Instr::PowI { d, .. }
            | Instr::PowC { d, .. }
            | Instr::RPowC { d, .. }
            | Instr::Pow { d, .. }
            | Instr::Call1 { d, .. }
            | Instr::Call2 { d, .. }
            | Instr::IfLe { d, .. } => *d = to,
        }
        self
    }
}

impl Tape {
    /// Lowers `nodes` (topological, root last, as `Graph::extract` returns them).
    pub(crate) fn lower(nodes: &[Node], n_vars: usize) -> Tape {
        let mut last_use = vec![0usize; nodes.len()];
        for (i, node) in nodes.iter().enumerate() {
            for op in node.operands() {
                last_use[op as usize] = i;
            }
        }
        if let Some(root) = last_use.last_mut() {
            *root = usize::MAX;
        }
        let mut lo = Lowering {
            regs: Registers { n_vars: n_vars as u32, next: n_vars as u32, free: Vec::new() },
            instrs: Vec::new(),
            scratch: Vec::new(),
        };
        let mut loc = vec![Operand::Imm(0.0); nodes.len()];
        for (i, &node) in nodes.iter().enumerate() {
            let at = |id: u32| loc[id as usize];
            use Operand::{Imm, Reg};
            // Each instruction is built with destination 0 and given its register below.
            let ins = match node {
                Node::Const(bits) => {
                    loc[i] = Imm(f64::from_bits(bits));
                    continue;
                }
                Node::Var(v) => {
                    loc[i] = Reg(v);
                    continue;
                }
                Node::Neg(a) => Instr::Neg { d: 0, a: lo.reg(at(a)) },
                Node::Add(a, b) => match (at(a), at(b)) {
                    (Reg(a), Imm(c)) | (Imm(c), Reg(a)) => Instr::AddC { d: 0, a, c },
                    (x, y) => Instr::Add { d: 0, a: lo.reg(x), b: lo.reg(y) },
                },
                Node::Sub(a, b) => match (at(a), at(b)) {
                    (Reg(a), Imm(c)) => Instr::AddC { d: 0, a, c: -c },
                    (Imm(c), Reg(a)) => Instr::RSubC { d: 0, a, c },
                    (x, y) => Instr::Sub { d: 0, a: lo.reg(x), b: lo.reg(y) },
                },
                Node::Mul(a, b) => match (at(a), at(b)) {
                    (Reg(a), Imm(c)) | (Imm(c), Reg(a)) => Instr::MulC { d: 0, a, c },
                    (x, y) => Instr::Mul { d: 0, a: lo.reg(x), b: lo.reg(y) },
                },
                Node::Div(a, b) => match (at(a), at(b)) {
                    (Reg(a), Imm(c)) => Instr::DivC { d: 0, a, c },
                    (Imm(c), Reg(a)) => Instr::RDivC { d: 0, a, c },
                    (x, y) => Instr::Div { d: 0, a: lo.reg(x), b: lo.reg(y) },
                },
                Node::Pow(a, b) => match (at(a), at(b)) {
                    (Reg(a), Imm(c)) => match small_int_exponent(c) {
                        Some(2) => Instr::Square { d: 0, a },
                        Some(n) => Instr::PowI { d: 0, a, n },
                        None => Instr::PowC { d: 0, a, c },
                    },
                    (Imm(c), Reg(a)) => Instr::RPowC { d: 0, a, c },
                    (x, y) => Instr::Pow { d: 0, a: lo.reg(x), b: lo.reg(y) },
                },
                Node::Call1(f, a) => Instr::Call1 { d: 0, f, a: lo.reg(at(a)) },
                Node::Call2(f, a, b) => Instr::Call2 { d: 0, f, a: lo.reg(at(a)), b: lo.reg(at(b)) },
                Node::IfLe(a, b, t, f) => {
                    Instr::IfLe { d: 0, a: lo.reg(at(a)), b: lo.reg(at(b)), t: lo.reg(at(t)), f: lo.reg(at(f)) }
                }
            };
            for op in node.operands() {
                if last_use[op as usize] == i {
                    if let Reg(r) = loc[op as usize] {
                        lo.regs.release(r);
                    }
                }
            }
            for r in std::mem::take(&mut lo.scratch) {
                lo.regs.release(r);
            }
            let d = lo.regs.take();
            lo.instrs.push(ins.with_dest(d));
            loc[i] = Reg(d);
        }
        let result = loc.last().copied().unwrap_or(Operand::Imm(f64::NAN));
        Tape { instrs: lo.instrs, n_vars, n_regs: lo.regs.next as usize, result }
    }

    /// The compile-time value, when the expression is a constant.
    pub(crate) fn constant(&self) -> Option<f64> {
        match self.result {
            Operand::Imm(c) => Some(c),
            Operand::Reg(_) => None,
        }
    }

    /// Number of instructions.
    pub(crate) fn len(&self) -> usize {
        self.instrs.len()
    }

    /// Number of registers, variables included.
    pub(crate) fn n_regs(&self) -> usize {
        self.n_regs
    }

    pub(crate) fn eval(&self, x: &[f64]) -> f64 {
        if let Operand::Imm(c) = self.result {
            return c;
        }
        match self.n_regs {
            0..=8 => self.eval_in(x, &mut [0.0; 8]),
            9..=32 => self.eval_in(x, &mut [0.0; 32]),
            n => self.eval_in(x, &mut vec![0.0; n]),
        }
    }

    fn load_vars<B: Bank + ?Sized>(&self, x: &[f64], r: &mut B) {
        for i in 0..self.n_vars {
            r.set(i as u32, x.get(i).copied().unwrap_or(f64::NAN));
        }
    }

    fn eval_in<B: Bank + ?Sized>(&self, x: &[f64], r: &mut B) -> f64 {
        self.load_vars(x, r);
        self.run(r);
        match self.result {
            Operand::Reg(i) => r.get(i),
            Operand::Imm(c) => c,
        }
    }

    fn run<B: Bank + ?Sized>(&self, r: &mut B) {
        for ins in &self.instrs {
            match *ins {
                Instr::Const { d, c } => r.set(d, c),
                Instr::Neg { d, a } => r.set(d, -r.get(a)),
                Instr::Add { d, a, b } => r.set(d, r.get(a) + r.get(b)),
                Instr::Sub { d, a, b } => r.set(d, r.get(a) - r.get(b)),
                Instr::Mul { d, a, b } => r.set(d, r.get(a) * r.get(b)),
                Instr::Div { d, a, b } => r.set(d, r.get(a) / r.get(b)),
                Instr::AddC { d, a, c } => r.set(d, r.get(a) + c),
                Instr::MulC { d, a, c } => r.set(d, r.get(a) * c),
                Instr::RSubC { d, a, c } => r.set(d, c - r.get(a)),
                Instr::DivC { d, a, c } => r.set(d, r.get(a) / c),
                Instr::RDivC { d, a, c } => r.set(d, c / r.get(a)),
                Instr::Square { d, a } => {
                    let x = r.get(a);
                    r.set(d, x * x);
                }
                Instr::PowI { d, a, n } => r.set(d, r.get(a).powi(n)),
                Instr::PowC { d, a, c } => r.set(d, r.get(a).powf(c)),
                Instr::RPowC { d, a, c } => r.set(d, pow(c, r.get(a))),
                Instr::Pow { d, a, b } => r.set(d, pow(r.get(a), r.get(b))),
                Instr::Call1 { d, f, a } => r.set(d, f.apply(r.get(a))),
                Instr::Call2 { d, f, a, b } => r.set(d, f.apply(r.get(a), r.get(b))),
                Instr::IfLe { d, a, b, t, f } => {
                    let pick = if r.get(a) <= r.get(b) { t } else { f };
                    r.set(d, r.get(pick));
                }
            }
        }
    }

    /// The value, and the gradient into `grad[..n_vars]` (fewer entries if `grad` is shorter).
    pub(crate) fn eval_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        match self.n_vars {
            1 => self.grad_fixed::<1>(x, grad),
            2 => self.grad_fixed::<2>(x, grad),
            3 => self.grad_fixed::<3>(x, grad),
            4 => self.grad_fixed::<4>(x, grad),
            5 => self.grad_fixed::<5>(x, grad),
            6 => self.grad_fixed::<6>(x, grad),
            n => self.grad_flat(x, grad, n),
        }
    }

    fn grad_fixed<const N: usize>(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        match self.n_regs {
            0..=8 => self.grad_in(x, grad, &mut [0.0; 8], &mut [[0.0; N]; 8]),
            9..=32 => self.grad_in(x, grad, &mut [0.0; 32], &mut [[0.0; N]; 32]),
            _ => self.grad_flat(x, grad, N),
        }
    }

    fn grad_flat(&self, x: &[f64], grad: &mut [f64], n: usize) -> f64 {
        let mut r = vec![0.0; self.n_regs];
        let mut t = Flat { t: vec![0.0; self.n_regs * n], n };
        self.grad_in(x, grad, &mut r, &mut t)
    }

    fn grad_in<B, T>(&self, x: &[f64], grad: &mut [f64], r: &mut B, t: &mut T) -> f64
    where
        B: Bank + ?Sized,
        T: Tangents,
    {
        self.load_vars(x, r);
        for i in 0..self.n_vars {
            t.seed(i);
        }
        self.run_tangents(r, t);
        let n = self.n_vars.min(grad.len());
        match self.result {
            Operand::Reg(i) => {
                t.store(i, &mut grad[..n]);
                r.get(i)
            }
            Operand::Imm(c) => {
                grad[..n].fill(0.0);
                c
            }
        }
    }

    fn run_tangents<B: Bank + ?Sized, T: Tangents>(&self, r: &mut B, t: &mut T) {
        for ins in &self.instrs {
            match *ins {
                Instr::Const { d, c } => {
                    r.set(d, c);
                    t.zero(d);
                }
                Instr::Neg { d, a } => {
                    r.set(d, -r.get(a));
                    t.scale(d, a, -1.0);
                }
                Instr::Add { d, a, b } => {
                    r.set(d, r.get(a) + r.get(b));
                    t.combine(d, a, 1.0, b, 1.0);
                }
                Instr::Sub { d, a, b } => {
                    r.set(d, r.get(a) - r.get(b));
                    t.combine(d, a, 1.0, b, -1.0);
                }
                Instr::Mul { d, a, b } => {
                    let (x, y) = (r.get(a), r.get(b));
                    r.set(d, x * y);
                    t.combine(d, a, y, b, x);
                }
                Instr::Div { d, a, b } => {
                    let (x, y) = (r.get(a), r.get(b));
                    let q = x / y;
                    r.set(d, q);
                    t.combine(d, a, 1.0 / y, b, -q / y);
                }
                Instr::AddC { d, a, c } => {
                    r.set(d, r.get(a) + c);
                    t.copy(d, a);
                }
                Instr::MulC { d, a, c } => {
                    r.set(d, r.get(a) * c);
                    t.scale(d, a, c);
                }
                Instr::RSubC { d, a, c } => {
                    r.set(d, c - r.get(a));
                    t.scale(d, a, -1.0);
                }
                Instr::DivC { d, a, c } => {
                    r.set(d, r.get(a) / c);
                    t.scale(d, a, 1.0 / c);
                }
                Instr::RDivC { d, a, c } => {
                    let x = r.get(a);
                    let q = c / x;
                    r.set(d, q);
                    t.scale(d, a, -q / x);
                }
                Instr::Square { d, a } => {
                    let x = r.get(a);
                    r.set(d, x * x);
                    t.scale(d, a, 2.0 * x);
                }
                Instr::PowI { d, a, n } => {
                    // n a^(n-1): no logarithm, so a negative base is fine.
                    let x = r.get(a);
                    r.set(d, x.powi(n));
                    t.scale(d, a, n as f64 * pow(x, (n - 1) as f64));
                }
                Instr::PowC { d, a, c } => {
                    let x = r.get(a);
                    r.set(d, x.powf(c));
                    t.scale_guarded(d, a, c * pow(x, c - 1.0));
                }
                Instr::RPowC { d, a, c } => {
                    let v = pow(c, r.get(a));
                    r.set(d, v);
                    t.scale_guarded(d, a, v * c.ln());
                }
                Instr::Pow { d, a, b } => {
                    let (x, y) = (r.get(a), r.get(b));
                    let v = pow(x, y);
                    r.set(d, v);
                    t.combine_guarded(d, a, y * pow(x, y - 1.0), b, v * x.ln());
                }
                Instr::Call1 { d, f, a } => {
                    let x = r.get(a);
                    let v = f.apply(x);
                    r.set(d, v);
                    t.scale_guarded(d, a, f.slope(x, v));
                }
                Instr::Call2 { d, f, a, b } => {
                    let (x, y) = (r.get(a), r.get(b));
                    r.set(d, f.apply(x, y));
                    match f {
                        Func2::Atan2 => {
                            let (sa, sb) = f.slopes(x, y);
                            t.combine_guarded(d, a, sa, b, sb);
                        }
                        // The selected argument's tangent, whatever the other one holds.
                        Func2::Min => t.copy(d, if x <= y { a } else { b }),
                        Func2::Max => t.copy(d, if x >= y { a } else { b }),
                    }
                }
                Instr::IfLe { d, a, b, t: yes, f: no } => {
                    let pick = if r.get(a) <= r.get(b) { yes } else { no };
                    r.set(d, r.get(pick));
                    t.copy(d, pick);
                }
            }
        }
    }
}

/// Register values. The fixed-size banks have a power-of-two length that the lowering's register
/// count never exceeds, and index modulo it, so the compiler drops the bounds checks (no `unsafe`).
trait Bank {
    fn get(&self, i: u32) -> f64;
    fn set(&mut self, i: u32, v: f64);
}

impl<const R: usize> Bank for [f64; R] {
    #[inline(always)]
    fn get(&self, i: u32) -> f64 {
        self[i as usize % R]
    }
    #[inline(always)]
    fn set(&mut self, i: u32, v: f64) {
        self[i as usize % R] = v;
    }
}

impl Bank for Vec<f64> {
    #[inline(always)]
    fn get(&self, i: u32) -> f64 {
        self[i as usize]
    }
    #[inline(always)]
    fn set(&mut self, i: u32, v: f64) {
        self[i as usize] = v;
    }
}

/// `alpha * t`, where a zero on either side gives exactly zero, so an infinite or NaN local
/// derivative (`sqrt` at 0, `ln` of a negative base) does not leak into a direction the operand
/// does not depend on; this matches the symbolic rule `0 * x = 0`. Only operations whose local
/// derivative can be non-finite at a finite value pay for the test.
#[inline(always)]
fn guarded(alpha: f64, t: f64) -> f64 {
    if alpha == 0.0 || t == 0.0 {
        0.0
    } else {
        alpha * t
    }
}

/// Per-register tangent vectors (d register / d x_i).
trait Tangents {
    fn seed(&mut self, var: usize);
    fn zero(&mut self, d: u32);
    fn copy(&mut self, d: u32, a: u32);
    /// `t[d] = alpha t[a]`, for an `alpha` that is finite wherever the value is.
    fn scale(&mut self, d: u32, a: u32, alpha: f64);
    /// `t[d] = alpha t[a] + beta t[b]`, for finite `alpha` and `beta` as above.
    fn combine(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64);
    /// `scale` through `guarded`.
    fn scale_guarded(&mut self, d: u32, a: u32, alpha: f64);
    /// `combine` through `guarded`.
    fn combine_guarded(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64);
    fn store(&self, r: u32, grad: &mut [f64]);
}

/// `R` registers of `N` tangent components each, both known at compile time, so the component
/// loops unroll and the indexing (modulo the power of two `R`) needs no bounds checks.
impl<const N: usize, const R: usize> Tangents for [[f64; N]; R] {
    fn seed(&mut self, var: usize) {
        let mut e = [0.0; N];
        e[var % N] = 1.0;
        self[var % R] = e;
    }
    #[inline(always)]
    fn zero(&mut self, d: u32) {
        self[d as usize % R] = [0.0; N];
    }
    #[inline(always)]
    fn copy(&mut self, d: u32, a: u32) {
        self[d as usize % R] = self[a as usize % R];
    }
    #[inline(always)]
    fn scale(&mut self, d: u32, a: u32, alpha: f64) {
        let ta = self[a as usize % R];
        self[d as usize % R] = ta.map(|t| alpha * t);
    }
    #[inline(always)]
    fn combine(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64) {
        let (ta, tb) = (self[a as usize % R], self[b as usize % R]);
        self[d as usize % R] = std::array::from_fn(|i| alpha * ta[i] + beta * tb[i]);
    }
    #[inline(always)]
    fn scale_guarded(&mut self, d: u32, a: u32, alpha: f64) {
        let ta = self[a as usize % R];
        self[d as usize % R] = ta.map(|t| guarded(alpha, t));
    }
    #[inline(always)]
    fn combine_guarded(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64) {
        let (ta, tb) = (self[a as usize % R], self[b as usize % R]);
        self[d as usize % R] = std::array::from_fn(|i| guarded(alpha, ta[i]) + guarded(beta, tb[i]));
    }
    fn store(&self, r: u32, grad: &mut [f64]) {
        for (g, &v) in grad.iter_mut().zip(&self[r as usize % R]) {
            *g = v;
        }
    }
}

/// Tangents of any width and any register count, stored register after register.
struct Flat {
    t: Vec<f64>,
    n: usize,
}

impl Flat {
    fn scale_with(&mut self, d: u32, a: u32, f: impl Fn(f64) -> f64) {
        let (d, a) = (d as usize * self.n, a as usize * self.n);
        for i in 0..self.n {
            self.t[d + i] = f(self.t[a + i]);
        }
    }
    fn combine_with(&mut self, d: u32, a: u32, b: u32, f: impl Fn(f64, f64) -> f64) {
        let (d, a, b) = (d as usize * self.n, a as usize * self.n, b as usize * self.n);
        for i in 0..self.n {
            self.t[d + i] = f(self.t[a + i], self.t[b + i]);
        }
    }
}

impl Tangents for Flat {
    fn seed(&mut self, var: usize) {
        let row = &mut self.t[var * self.n..(var + 1) * self.n];
        row.fill(0.0);
        row[var] = 1.0;
    }
    fn zero(&mut self, d: u32) {
        let d = d as usize * self.n;
        self.t[d..d + self.n].fill(0.0);
    }
    fn copy(&mut self, d: u32, a: u32) {
        let (d, a) = (d as usize * self.n, a as usize * self.n);
        self.t.copy_within(a..a + self.n, d);
    }
    fn scale(&mut self, d: u32, a: u32, alpha: f64) {
        self.scale_with(d, a, |t| alpha * t);
    }
    fn combine(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64) {
        self.combine_with(d, a, b, |ta, tb| alpha * ta + beta * tb);
    }
    fn scale_guarded(&mut self, d: u32, a: u32, alpha: f64) {
        self.scale_with(d, a, |t| guarded(alpha, t));
    }
    fn combine_guarded(&mut self, d: u32, a: u32, alpha: f64, b: u32, beta: f64) {
        self.combine_with(d, a, b, |ta, tb| guarded(alpha, ta) + guarded(beta, tb));
    }
    fn store(&self, r: u32, grad: &mut [f64]) {
        let r = r as usize * self.n;
        for (i, g) in grad.iter_mut().enumerate() {
            *g = self.t[r + i];
        }
    }
}
