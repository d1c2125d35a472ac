//! The expression as a hash-consed graph, its simplifying constructors and its symbolic derivative.
//!
//! Owns: `Graph`, a list of nodes in topological order (every operand comes before its user), built
//! only through constructors that fold constants and apply the light rules `0*x = 0`, `1*x = x`,
//! `x+0 = x`, `x^1 = x`, `--x = x` and friends. Every pass over it is a plain loop, never a
//! recursion, so no expression can overflow the stack. It must not know about text or tapes.

use std::collections::HashMap;

use super::functions::{pow, Func1, Func2};

/// Index of a node in its graph.
pub(crate) type Id = u32;

/// One operation. Constants hold their bit pattern so that nodes can be hashed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Node {
    Const(u64),
    Var(u32),
    Neg(Id),
    Add(Id, Id),
    Sub(Id, Id),
    Mul(Id, Id),
    Div(Id, Id),
    Pow(Id, Id),
    Call1(Func1, Id),
    Call2(Func2, Id, Id),
    /// `if a <= b { t } else { f }`: not in the grammar, it is how the derivative of `min` and
    /// `max` follows the selected argument.
    IfLe(Id, Id, Id, Id),
}

impl Node {
    /// The operands, in order.
    pub(crate) fn operands(&self) -> impl Iterator<Item = Id> {
        let (list, n): ([Id; 4], usize) = match *self {
            Node::Const(_) | Node::Var(_) => ([0; 4], 0),
            Node::Neg(a) | Node::Call1(_, a) => ([a, 0, 0, 0], 1),
            Node::Add(a, b)
            | Node::Sub(a, b)
            | Node::Mul(a, b)
            | Node::Div(a, b)
            | Node::Pow(a, b)
            | Node::Call2(_, a, b) => ([a, b, 0, 0], 2),
            Node::IfLe(a, b, t, f) => ([a, b, t, f], 4),
        };
        list.into_iter().take(n)
    }

    /// The same operation on renumbered operands.
    fn map(self, m: impl Fn(Id) -> Id) -> Node {
        match self {
            Node::Const(_) | Node::Var(_) => self,
            Node::Neg(a) => Node::Neg(m(a)),
            Node::Add(a, b) => Node::Add(m(a), m(b)),
            Node::Sub(a, b) => Node::Sub(m(a), m(b)),
            Node::Mul(a, b) => Node::Mul(m(a), m(b)),
            Node::Div(a, b) => Node::Div(m(a), m(b)),
            Node::Pow(a, b) => Node::Pow(m(a), m(b)),
            Node::Call1(f, a) => Node::Call1(f, m(a)),
            Node::Call2(f, a, b) => Node::Call2(f, m(a), m(b)),
            Node::IfLe(a, b, t, f) => Node::IfLe(m(a), m(b), m(t), m(f)),
        }
    }
}

/// A graph under construction: identical nodes are stored once.
#[derive(Default)]
pub(crate) struct Graph {
    nodes: Vec<Node>,
    index: HashMap<Node, Id>,
}

impl Graph {
    pub(crate) fn new() -> Self {
        Graph::default()
    }

    fn intern(&mut self, node: Node) -> Id {
        if let Some(&id) = self.index.get(&node) {
            return id;
        }
        let id = self.nodes.len() as Id;
        self.nodes.push(node);
        self.index.insert(node, id);
        id
    }

    /// The value of node `id` when it is a constant.
    pub(crate) fn value(&self, id: Id) -> Option<f64> {
        match self.nodes[id as usize] {
            Node::Const(bits) => Some(f64::from_bits(bits)),
            _ => None,
        }
    }

    fn is(&self, id: Id, v: f64) -> bool {
        self.value(id) == Some(v)
    }

    pub(crate) fn constant(&mut self, v: f64) -> Id {
        // One NaN is as good as another; keep a single node for them.
        let v = if v.is_nan() { f64::NAN } else { v };
        self.intern(Node::Const(v.to_bits()))
    }

    pub(crate) fn var(&mut self, i: u32) -> Id {
        self.intern(Node::Var(i))
    }

    pub(crate) fn neg(&mut self, a: Id) -> Id {
        if let Some(x) = self.value(a) {
            return self.constant(-x);
        }
        if let Node::Neg(inner) = self.nodes[a as usize] {
            return inner;
        }
        self.intern(Node::Neg(a))
    }

    pub(crate) fn add(&mut self, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(x + y),
            (Some(0.0), _) => b,
            (_, Some(0.0)) => a,
            _ => self.intern(Node::Add(a, b)),
        }
    }

    pub(crate) fn sub(&mut self, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(x - y),
            (Some(0.0), _) => self.neg(b),
            (_, Some(0.0)) => a,
            _ => self.intern(Node::Sub(a, b)),
        }
    }

    pub(crate) fn mul(&mut self, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(x * y),
            (Some(0.0), _) | (_, Some(0.0)) => self.constant(0.0),
            (Some(1.0), _) => b,
            (_, Some(1.0)) => a,
            (Some(-1.0), _) => self.neg(b),
            (_, Some(-1.0)) => self.neg(a),
            _ => self.intern(Node::Mul(a, b)),
        }
    }

    pub(crate) fn div(&mut self, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(x / y),
            (Some(0.0), _) => self.constant(0.0),
            (_, Some(1.0)) => a,
            (_, Some(-1.0)) => self.neg(a),
            _ => self.intern(Node::Div(a, b)),
        }
    }

    pub(crate) fn pow(&mut self, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(pow(x, y)),
            (_, Some(0.0)) => self.constant(1.0),
            (_, Some(1.0)) => a,
            (Some(1.0), _) => self.constant(1.0),
            _ => self.intern(Node::Pow(a, b)),
        }
    }

    pub(crate) fn call1(&mut self, f: Func1, a: Id) -> Id {
        match self.value(a) {
            Some(x) => self.constant(f.apply(x)),
            None => self.intern(Node::Call1(f, a)),
        }
    }

    pub(crate) fn call2(&mut self, f: Func2, a: Id, b: Id) -> Id {
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => self.constant(f.apply(x, y)),
            _ if a == b && f != Func2::Atan2 => a,
            _ => self.intern(Node::Call2(f, a, b)),
        }
    }

    pub(crate) fn if_le(&mut self, a: Id, b: Id, t: Id, f: Id) -> Id {
        if t == f {
            return t;
        }
        match (self.value(a), self.value(b)) {
            (Some(x), Some(y)) => {
                if x <= y {
                    t
                } else {
                    f
                }
            }
            _ => self.intern(Node::IfLe(a, b, t, f)),
        }
    }

    /// Rebuilds `node` (whose operands are already ids of this graph) through the constructors.
    fn rebuild(&mut self, node: Node) -> Id {
        match node {
            Node::Const(bits) => self.constant(f64::from_bits(bits)),
            Node::Var(i) => self.var(i),
            Node::Neg(a) => self.neg(a),
            Node::Add(a, b) => self.add(a, b),
            Node::Sub(a, b) => self.sub(a, b),
            Node::Mul(a, b) => self.mul(a, b),
            Node::Div(a, b) => self.div(a, b),
            Node::Pow(a, b) => self.pow(a, b),
            Node::Call1(f, a) => self.call1(f, a),
            Node::Call2(f, a, b) => self.call2(f, a, b),
            Node::IfLe(a, b, t, f) => self.if_le(a, b, t, f),
        }
    }

    /// The nodes that `root` needs, renumbered densely in topological order; `root` is the last.
    pub(crate) fn extract(&self, root: Id) -> Vec<Node> {
        let mut needed = vec![false; root as usize + 1];
        needed[root as usize] = true;
        for i in (0..=root as usize).rev() {
            if needed[i] {
                for op in self.nodes[i].operands() {
                    needed[op as usize] = true;
                }
            }
        }
        let mut new_id = vec![0 as Id; root as usize + 1];
        let mut out = Vec::new();
        for i in 0..=root as usize {
            if needed[i] {
                new_id[i] = out.len() as Id;
                out.push(self.nodes[i].map(|op| new_id[op as usize]));
            }
        }
        out
    }
}

/// The partial derivative with respect to variable `var` of the expression whose nodes are `nodes`
/// (topological, root last), as a new extracted node list. It differentiates forward through the
/// list, so each node's derivative is built once and shared wherever the node is used.
pub(crate) fn derivative(nodes: &[Node], var: u32) -> Vec<Node> {
    let mut g = Graph::new();
    // `old[i]` is node i rebuilt in the new graph, `d[i]` its derivative.
    let mut old: Vec<Id> = Vec::with_capacity(nodes.len());
    let mut d: Vec<Id> = Vec::with_capacity(nodes.len());
    let zero = g.constant(0.0);
    let one = g.constant(1.0);
    for &node in nodes {
        let renumbered = node.map(|op| old[op as usize]);
        let this = g.rebuild(renumbered);
        // A node none of whose operands depends on the variable has derivative 0, whatever its
        // local slope: without this, `x/0` folded `0/0` into a NaN derivative with respect to `y`.
        let constant = node.operands().all(|op| g.is(d[op as usize], 0.0));
        let dn = |i: Id| d[i as usize];
        let id = match node {
            Node::Var(i) if i == var => one,
            _ if constant => zero,
            Node::Const(_) => zero,
            Node::Var(_) => zero,
            Node::Neg(a) => g.neg(dn(a)),
            Node::Add(a, b) => g.add(dn(a), dn(b)),
            Node::Sub(a, b) => g.sub(dn(a), dn(b)),
            Node::Mul(a, b) => {
                let (a0, b0) = (old[a as usize], old[b as usize]);
                let left = g.mul(dn(a), b0);
                let right = g.mul(a0, dn(b));
                g.add(left, right)
            }
            Node::Div(a, b) => {
                // (a/b)' = (a' - (a/b) b') / b.
                let b0 = old[b as usize];
                let q_db = g.mul(this, dn(b));
                let num = g.sub(dn(a), q_db);
                g.div(num, b0)
            }
            Node::Pow(a, b) => {
                let (a0, b0) = (old[a as usize], old[b as usize]);
                // The power rule b a^(b-1) a' needs no logarithm, so a negative base with a
                // constant exponent (x^2 at x = -3) differentiates correctly; the term a^b ln(a) b'
                // is only built when the exponent depends on the variable.
                let da = dn(a);
                let power_term = if g.is(da, 0.0) {
                    zero
                } else {
                    let b_minus_1 = g.sub(b0, one);
                    let p = g.pow(a0, b_minus_1);
                    let slope = g.mul(b0, p);
                    g.mul(slope, da)
                };
                let db = dn(b);
                let exp_term = if g.is(db, 0.0) {
                    zero
                } else {
                    let ln_a = g.call1(Func1::Log, a0);
                    let slope = g.mul(this, ln_a);
                    g.mul(slope, db)
                };
                g.add(power_term, exp_term)
            }
            Node::Call1(f, a) => {
                let da = dn(a);
                if g.is(da, 0.0) {
                    zero
                } else {
                    let slope = symbolic_slope(&mut g, f, old[a as usize], this);
                    g.mul(slope, da)
                }
            }
            Node::Call2(Func2::Atan2, a, b) => {
                // atan2(a, b)' = (b a' - a b') / (a^2 + b^2).
                let (a0, b0) = (old[a as usize], old[b as usize]);
                let l = g.mul(b0, dn(a));
                let r = g.mul(a0, dn(b));
                let num = g.sub(l, r);
                let aa = g.mul(a0, a0);
                let bb = g.mul(b0, b0);
                let den = g.add(aa, bb);
                g.div(num, den)
            }
            Node::Call2(Func2::Min, a, b) => {
                let (a0, b0) = (old[a as usize], old[b as usize]);
                g.if_le(a0, b0, dn(a), dn(b))
            }
            Node::Call2(Func2::Max, a, b) => {
                let (a0, b0) = (old[a as usize], old[b as usize]);
                g.if_le(b0, a0, dn(a), dn(b))
            }
            Node::IfLe(a, b, t, f) => {
                let (a0, b0) = (old[a as usize], old[b as usize]);
                g.if_le(a0, b0, dn(t), dn(f))
            }
        };
        old.push(this);
        d.push(id);
    }
    let root = d.last().copied().unwrap_or(zero);
    g.extract(root)
}

/// `f'(a)` as a node, where `this` is the node `f(a)`; the same formulas as `Func1::slope`.
fn symbolic_slope(g: &mut Graph, f: Func1, a: Id, this: Id) -> Id {
    let one = g.constant(1.0);
    match f {
        Func1::Sin => g.call1(Func1::Cos, a),
        Func1::Cos => {
            let s = g.call1(Func1::Sin, a);
            g.neg(s)
        }
        Func1::Tan => {
            let t2 = g.mul(this, this);
            g.add(one, t2)
        }
        Func1::Asin | Func1::Acos => {
            let a2 = g.mul(a, a);
            let rest = g.sub(one, a2);
            let root = g.call1(Func1::Sqrt, rest);
            let num = g.constant(if f == Func1::Asin { 1.0 } else { -1.0 });
            g.div(num, root)
        }
        Func1::Atan => {
            let a2 = g.mul(a, a);
            let den = g.add(one, a2);
            g.div(one, den)
        }
        Func1::Sinh => g.call1(Func1::Cosh, a),
        Func1::Cosh => g.call1(Func1::Sinh, a),
        Func1::Tanh => {
            let t2 = g.mul(this, this);
            g.sub(one, t2)
        }
        Func1::Exp => this,
        Func1::Log => g.div(one, a),
        Func1::Sqrt => {
            let half = g.constant(0.5);
            g.div(half, this)
        }
        Func1::Abs => g.call1(Func1::Sign, a),
        Func1::Floor | Func1::Ceil | Func1::Sign => g.constant(0.0),
    }
}
