//! The expression compiler: the strings of a spec (`f`, `g`, `cbf`, guards, ...) compiled once into
//! fast, thread-safe functions of the state with exact gradients.
//!
//! Owns: the grammar of docs/contract.md, "Expressions", name resolution against a `Scope` (variables first,
//! then parameters, folded in as constants, then `pi`), errors with the character position and
//! token at fault, constant folding, a flat register tape for evaluation, forward-mode gradients
//! and symbolic partial derivatives. It must not know about specs, JSON paths, grids or modes: the
//! caller says where an expression came from when it reports an error.
//!
//! Pipeline: text -> `parse` (operator precedence with an explicit stack, depth-limited) -> `graph`
//! (hash-consed nodes, folded and lightly simplified as they are built) -> `tape` (instructions
//! with immediates, registers reused by last use). No stage recurses, so no input can overflow the
//! stack, and none panics on any input.
//!
//! Semantics worth knowing: `^` is right-associative and binds tighter than unary minus
//! (`-x^2 = -(x^2)`, `2^-1 = 0.5`); `log` is the natural logarithm; `sign(0) = 0`; `min` and `max`
//! propagate NaN and, on a tie, select their first argument (which is the branch their derivative
//! follows); `abs' = sign`; `floor`, `ceil` and `sign` have derivative 0; `a^c` with a constant `c`
//! differentiates as `c a^(c-1)`, so a negative base with an integer exponent is fine; an infinite
//! local slope (`sqrt` at 0) stays in the directions its operand depends on. Folding
//! evaluates the same operations as the tape, so a folded constant is what the tape would compute.
//! The simplifier uses `0*x = 0` and `0/x = 0`, which differ from IEEE arithmetic only where `x`
//! is infinite or NaN.

mod error;
mod functions;
mod graph;
mod parse;
mod tape;

pub use error::{ExprError, ExprErrorKind};

use graph::Node;
use tape::Tape;

/// The names an expression may use: `vars[i]` is read from `x[i]` at evaluation; `params` are
/// folded in as constants at compile time.
#[derive(Clone, Copy, Debug)]
pub struct Scope<'a> {
    pub vars: &'a [&'a str],
    pub params: &'a [(&'a str, f64)],
}

/// Bounds on what `Expr::compile` accepts, so that hostile input costs little.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Longest source, in characters.
    pub max_len: usize,
    /// Deepest nesting of parentheses, calls and pending operators.
    pub max_depth: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_len: 4096, max_depth: 100 }
    }
}

/// A compiled expression of `n_vars` variables. Cheap to evaluate from many threads at once.
#[derive(Clone, Debug)]
pub struct Expr {
    source: String,
    var_names: Vec<String>,
    /// The folded graph, topological with the root last; kept for `derivative`.
    nodes: Vec<Node>,
    tape: Tape,
    depends: Vec<bool>,
}

impl Expr {
    /// Parses, resolves, folds and lowers `src`.
    pub fn compile(src: &str, scope: &Scope, limits: &Limits) -> Result<Expr, ExprError> {
        let max = limits.max_len;
        if src.len() > max && src.chars().take(max.saturating_add(1)).count() > max {
            return Err(ExprError::new(ExprErrorKind::TooLong { max }, max, ""));
        }
        let (graph, root) = parse::parse(src, scope, limits)?;
        let var_names = scope.vars.iter().map(|v| v.to_string()).collect();
        Ok(Expr::from_nodes(src.to_string(), var_names, graph.extract(root)))
    }

    fn from_nodes(source: String, var_names: Vec<String>, nodes: Vec<Node>) -> Expr {
        let n_vars = var_names.len();
        let mut depends = vec![false; n_vars];
        for node in &nodes {
            if let Node::Var(i) = *node {
                if let Some(d) = depends.get_mut(i as usize) {
                    *d = true;
                }
            }
        }
        let tape = Tape::lower(&nodes, n_vars);
        Expr { source, var_names, nodes, tape, depends }
    }

    /// The value at `x`, where `x[i]` is the value of `scope.vars[i]`. Entries past `x.len()` read
    /// as NaN; extra entries are ignored.
    #[inline]
    pub fn eval(&self, x: &[f64]) -> f64 {
        self.tape.eval(x)
    }

    /// The value at `x`, and the exact gradient (forward-mode over the tape) in `grad[i] =
    /// d/dx_i` for `i < min(n_vars, grad.len())`.
    #[inline]
    pub fn eval_grad(&self, x: &[f64], grad: &mut [f64]) -> f64 {
        self.tape.eval_grad(x, grad)
    }

    /// The symbolic partial derivative with respect to variable `var`, simplified and compiled.
    /// A `var` past `n_vars` gives the constant 0.
    pub fn derivative(&self, var: usize) -> Expr {
        let name = self.var_names.get(var).cloned().unwrap_or_else(|| format!("x{var}"));
        let source = format!("d({})/d{}", self.source, name);
        let nodes = match u32::try_from(var) {
            Ok(v) if var < self.var_names.len() => graph::derivative(&self.nodes, v),
            _ => {
                let mut g = graph::Graph::new();
                let zero = g.constant(0.0);
                g.extract(zero)
            }
        };
        Expr::from_nodes(source, self.var_names.clone(), nodes)
    }

    /// The value when the expression depends on no variable (after folding parameters).
    pub fn constant_value(&self) -> Option<f64> {
        self.tape.constant()
    }

    /// Whether the folded expression reads variable `var`.
    pub fn depends_on(&self, var: usize) -> bool {
        self.depends.get(var).copied().unwrap_or(false)
    }

    /// The source text (for a derivative, `d(source)/dname`).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The folded expression written out node by node, constants as their bits and variables by
    /// index: what the expression computes, whatever its text or parameter names were.
    pub fn canonical(&self) -> String {
        format!("{:?}", self.nodes)
    }

    /// The number of variables of the scope it was compiled in.
    pub fn n_vars(&self) -> usize {
        self.var_names.len()
    }

    /// The number of tape instructions (a measure of evaluation cost).
    pub fn tape_len(&self) -> usize {
        self.tape.len()
    }

    /// The number of registers evaluation uses, variables included.
    pub fn register_count(&self) -> usize {
        self.tape.n_regs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn compile(src: &str) -> Expr {
        let scope = Scope { vars: &["x", "y"], params: &[("k", 3.0)] };
        match Expr::compile(src, &scope, &Limits::default()) {
            Ok(e) => e,
            Err(e) => panic!("{src}: {e}"),
        }
    }

    #[test]
    fn params_and_constant_subtrees_fold_into_immediates() {
        // (k*2)*x folds to one multiply by 6.
        let e = compile("k*2*x");
        assert_eq!(e.tape_len(), 1);
        assert_eq!(e.eval(&[1.5, 0.0]), 9.0);
        assert_eq!(compile("k^2 + sin(0)").constant_value(), Some(9.0));
    }

    #[test]
    fn registers_are_reused() {
        // A left-deep chain needs one temporary however long it is.
        let e = compile("x*y + x*y*2 + sin(x) + cos(y) + x/y + y - x");
        assert!(e.register_count() <= 4, "{} registers", e.register_count());
    }

    #[test]
    fn shared_subexpressions_are_computed_once() {
        let e = compile("sin(x*y) + sin(x*y)");
        assert_eq!(e.tape_len(), 3);
    }

    #[test]
    fn many_live_values_spill_to_heap_registers() {
        // Right-nested sums keep every product alive until the innermost one is done.
        let terms: Vec<String> = (1..=20).flat_map(|k| [format!("x*{k}.5"), format!("y*{k}.25")]).collect();
        let src = format!("{}{}", terms.join(" + ("), ")".repeat(terms.len() - 1));
        let e = compile(&src);
        assert!(e.register_count() > 32, "{} registers", e.register_count());
        let wx: f64 = (1..=20).map(|k| k as f64 + 0.5).sum();
        let wy: f64 = (1..=20).map(|k| k as f64 + 0.25).sum();
        let mut g = [0.0; 2];
        let v = e.eval_grad(&[2.0, 3.0], &mut g);
        assert_eq!(v, e.eval(&[2.0, 3.0]));
        assert!((v - (2.0 * wx + 3.0 * wy)).abs() < 1e-9);
        assert_eq!(g, [wx, wy]);
    }

    #[test]
    fn wide_scopes_use_the_flat_tangent_path() {
        let names: Vec<String> = (0..9).map(|i| format!("v{i}")).collect();
        let vars: Vec<&str> = names.iter().map(String::as_str).collect();
        let scope = Scope { vars: &vars, params: &[] };
        let e = Expr::compile("v0*v8 + v3^2", &scope, &Limits::default()).unwrap();
        let x: Vec<f64> = (0..9).map(|i| i as f64 + 1.0).collect();
        let mut g = vec![f64::NAN; 9];
        assert_eq!(e.eval_grad(&x, &mut g), 9.0 + 16.0);
        assert_eq!(g, vec![9.0, 0.0, 0.0, 8.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
}
