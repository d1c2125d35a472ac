//! Text to graph: the tokenizer and an operator-precedence parser with an explicit stack.
//!
//! Owns: the grammar of docs/contract.md, "Expressions" (precedence, associativity, calls and arities), name
//! resolution (variables, then parameters, then `pi`) and every error position. The parser never
//! recurses: it keeps its pending operators on a `Vec` whose length is the nesting depth, and stops
//! with `TooDeep` when that passes the limit. It must not evaluate or differentiate anything beyond
//! the folding that the graph constructors do.

use super::error::{ExprError, ExprErrorKind};
use super::functions::Builtin;
use super::graph::{Graph, Id};
use super::{Limits, Scope};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Ident,
    LParen,
    RParen,
    Comma,
    Plus,
    Minus,
    Star,
    Slash,
    Caret,
}

#[derive(Clone, Copy, Debug)]
struct Token<'a> {
    tok: Tok,
    /// Character offset of the token's first character.
    pos: usize,
    text: &'a str,
}

/// Splits the source into tokens on demand, so that the first error in reading order is the one
/// reported.
struct Lexer<'a> {
    src: &'a str,
    /// Byte offset of the next character.
    at: usize,
    /// Character offset of the next character.
    pos: usize,
    peeked: Option<Result<Option<Token<'a>>, ExprError>>,
}

fn is_ident_start(c: char) -> bool {
    c.is_ascii_alphabetic() || c == '_'
}

fn is_ident_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

impl<'a> Lexer<'a> {
    fn new(src: &'a str) -> Self {
        Lexer { src, at: 0, pos: 0, peeked: None }
    }

    fn next(&mut self) -> Result<Option<Token<'a>>, ExprError> {
        match self.peeked.take() {
            Some(t) => t,
            None => self.scan(),
        }
    }

    fn peek(&mut self) -> &Result<Option<Token<'a>>, ExprError> {
        if self.peeked.is_none() {
            self.peeked = Some(self.scan());
        }
        self.peeked.get_or_insert(Ok(None))
    }

    fn peek_char(&self, skip: usize) -> Option<char> {
        self.src[self.at..].chars().nth(skip)
    }

    /// Consumes `n` characters and returns their text.
    fn take(&mut self, n: usize) -> &'a str {
        let start = self.at;
        for c in self.src[self.at..].chars().take(n) {
            self.at += c.len_utf8();
            self.pos += 1;
        }
        &self.src[start..self.at]
    }

    fn scan(&mut self) -> Result<Option<Token<'a>>, ExprError> {
        while let Some(c) = self.peek_char(0) {
            if c.is_whitespace() {
                self.take(1);
            } else {
                break;
            }
        }
        let pos = self.pos;
        let Some(c) = self.peek_char(0) else {
            return Ok(None);
        };
        let tok = match c {
            '(' => Some(Tok::LParen),
            ')' => Some(Tok::RParen),
            ',' => Some(Tok::Comma),
            '+' => Some(Tok::Plus),
            '-' => Some(Tok::Minus),
            '*' => Some(Tok::Star),
            '/' => Some(Tok::Slash),
            '^' => Some(Tok::Caret),
            _ => None,
        };
        if let Some(tok) = tok {
            let text = self.take(1);
            return Ok(Some(Token { tok, pos, text }));
        }
        if c.is_ascii_digit() || c == '.' {
            return self.number(pos).map(Some);
        }
        if is_ident_start(c) {
            let n = self.src[self.at..].chars().take_while(|&c| is_ident_char(c)).count();
            let text = self.take(n);
            return Ok(Some(Token { tok: Tok::Ident, pos, text }));
        }
        let text = self.take(1);
        Err(ExprError::new(ExprErrorKind::UnexpectedToken, pos, text))
    }

    /// A literal: `3`, `2.5`, `.5`, `2.`, `1e-3`. An `e` followed by a letter ends the number (so
    /// the error falls on the name after it); a number running into a second `.` is malformed as a
    /// whole, and so is one too large for an `f64`.
    fn number(&mut self, pos: usize) -> Result<Token<'a>, ExprError> {
        let rest = &self.src[self.at..];
        let bytes = rest.as_bytes();
        let digits_from = |mut i: usize| {
            while i < bytes.len() && bytes[i].is_ascii_digit() {
                i += 1;
            }
            i
        };
        let int_end = digits_from(0);
        let mut end = int_end;
        let mut frac_digits = 0;
        if end < bytes.len() && bytes[end] == b'.' {
            let frac_end = digits_from(end + 1);
            frac_digits = frac_end - end - 1;
            end = frac_end;
        }
        let mut bad = int_end == 0 && frac_digits == 0;
        if !bad && end < bytes.len() && (bytes[end] == b'e' || bytes[end] == b'E') {
            let mut i = end + 1;
            if i < bytes.len() && (bytes[i] == b'+' || bytes[i] == b'-') {
                i += 1;
            }
            let exp_end = digits_from(i);
            if exp_end > i {
                end = exp_end;
            } else if i == end + 1 && i < bytes.len() && is_ident_start(bytes[i] as char) {
                // `2ex`: the number is `2` and a name follows.
            } else {
                // `1e`, `1e+`, `1e-)`: an exponent with no digits.
                end = exp_end;
                bad = true;
            }
        }
        if end < bytes.len() && bytes[end] == b'.' {
            while end < bytes.len() && (bytes[end].is_ascii_digit() || bytes[end] == b'.') {
                end += 1;
            }
            bad = true;
        }
        // Everything consumed is ASCII, so characters and bytes agree.
        let text = self.take(end);
        let value = if bad { None } else { text.parse::<f64>().ok().filter(|v| v.is_finite()) };
        match value {
            Some(v) => Ok(Token { tok: Tok::Num(v), pos, text }),
            None => Err(ExprError::new(ExprErrorKind::BadNumber, pos, text)),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

impl BinOp {
    fn precedence(self) -> u8 {
        match self {
            BinOp::Add | BinOp::Sub => 1,
            BinOp::Mul | BinOp::Div => 2,
            BinOp::Pow => 4,
        }
    }
}

/// Unary minus and plus sit between `*` and `^`: `-x^2 = -(x^2)`, `-x*y = (-x)*y`.
const UNARY_PRECEDENCE: u8 = 3;

/// An operator or bracket waiting for its operands.
#[derive(Clone, Copy, Debug)]
enum Pending<'a> {
    Paren,
    Call { f: Builtin, name: &'a str, pos: usize, args: usize },
    Neg,
    Plus,
    Binary(BinOp),
}

impl Pending<'_> {
    fn precedence(&self) -> Option<u8> {
        match self {
            Pending::Neg | Pending::Plus => Some(UNARY_PRECEDENCE),
            Pending::Binary(op) => Some(op.precedence()),
            Pending::Paren | Pending::Call { .. } => None,
        }
    }
}

struct Parser<'a, 's> {
    lexer: Lexer<'a>,
    scope: &'s Scope<'s>,
    max_depth: usize,
    graph: Graph,
    operands: Vec<Id>,
    pending: Vec<Pending<'a>>,
}

/// Parses `src` into `graph`'s node for the whole expression. The length limit is checked by the
/// caller.
pub(crate) fn parse(src: &str, scope: &Scope, limits: &Limits) -> Result<(Graph, Id), ExprError> {
    let mut p = Parser {
        lexer: Lexer::new(src),
        scope,
        max_depth: limits.max_depth,
        graph: Graph::new(),
        operands: Vec::new(),
        pending: Vec::new(),
    };
    let root = p.run()?;
    Ok((p.graph, root))
}

fn unexpected(t: &Token) -> ExprError {
    ExprError::new(ExprErrorKind::UnexpectedToken, t.pos, t.text)
}

impl<'a> Parser<'a, '_> {
    fn end_pos(&self) -> usize {
        self.lexer.pos
    }

    fn push(&mut self, item: Pending<'a>, at: &Token) -> Result<(), ExprError> {
        if self.pending.len() >= self.max_depth {
            return Err(ExprError::new(ExprErrorKind::TooDeep { max: self.max_depth }, at.pos, at.text));
        }
        self.pending.push(item);
        Ok(())
    }

    fn pop_operand(&mut self) -> Result<Id, ExprError> {
        // The state machine always leaves an operand here; if it did not, an early end is the
        // truthful description.
        self.operands.pop().ok_or_else(|| ExprError::new(ExprErrorKind::UnexpectedEnd, self.lexer.pos, ""))
    }

    /// Applies the operator on top of the pending stack to its operands.
    fn reduce(&mut self) -> Result<(), ExprError> {
        let Some(top) = self.pending.pop() else {
            return Ok(());
        };
        let id = match top {
            Pending::Neg => {
                let a = self.pop_operand()?;
                self.graph.neg(a)
            }
            Pending::Plus => self.pop_operand()?,
            Pending::Binary(op) => {
                let b = self.pop_operand()?;
                let a = self.pop_operand()?;
                let g = &mut self.graph;
                match op {
                    BinOp::Add => g.add(a, b),
                    BinOp::Sub => g.sub(a, b),
                    BinOp::Mul => g.mul(a, b),
                    BinOp::Div => g.div(a, b),
                    BinOp::Pow => g.pow(a, b),
                }
            }
            Pending::Paren | Pending::Call { .. } => {
                // Brackets are closed by `)` and `,` in `run`, never reduced.
                self.pending.push(top);
                return Ok(());
            }
        };
        self.operands.push(id);
        Ok(())
    }

    /// Reduces every operator above the innermost open bracket.
    fn reduce_to_bracket(&mut self) -> Result<(), ExprError> {
        while matches!(self.pending.last(), Some(p) if p.precedence().is_some()) {
            self.reduce()?;
        }
        Ok(())
    }

    /// Finishes a call (already popped from the pending stack) whose `args` arguments are on top
    /// of the operand stack.
    fn finish_call(&mut self, f: Builtin, name: &str, pos: usize, args: usize) -> Result<(), ExprError> {
        if let Err(expected) = f.check_arity(args) {
            return Err(ExprError::new(ExprErrorKind::WrongArity { expected, found: args }, pos, name));
        }
        let first = self.operands.len().saturating_sub(args);
        let list: Vec<Id> = self.operands.drain(first..).collect();
        let g = &mut self.graph;
        let id = match (f, list.as_slice()) {
            (Builtin::One(f1), &[a]) => g.call1(f1, a),
            (Builtin::Two(f2), &[a, b]) => g.call2(f2, a, b),
            (Builtin::Pow, &[a, b]) => g.pow(a, b),
            (Builtin::Variadic(f2), &[first, ref rest @ ..]) => rest.iter().fold(first, |acc, &b| g.call2(f2, acc, b)),
            _ => return Err(ExprError::new(ExprErrorKind::UnexpectedEnd, self.lexer.pos, "")),
        };
        self.operands.push(id);
        Ok(())
    }

    fn resolve(&mut self, t: &Token) -> Result<Id, ExprError> {
        let name = t.text;
        if let Some(i) = self.scope.vars.iter().position(|&v| v == name) {
            return Ok(self.graph.var(i as u32));
        }
        if let Some(&(_, v)) = self.scope.params.iter().find(|(p, _)| *p == name) {
            return Ok(self.graph.constant(v));
        }
        if name == "pi" {
            return Ok(self.graph.constant(std::f64::consts::PI));
        }
        Err(ExprError::new(ExprErrorKind::UnknownName, t.pos, name))
    }

    fn run(&mut self) -> Result<Id, ExprError> {
        let mut expect_operand = true;
        let mut seen_any = false;
        // True right after the `(` of a call, where `)` means a call with no arguments.
        let mut call_opened = false;
        loop {
            let token = self.lexer.next()?;
            let just_opened = std::mem::take(&mut call_opened);
            let Some(t) = token else {
                if !seen_any {
                    return Err(ExprError::new(ExprErrorKind::Empty, 0, ""));
                }
                if expect_operand {
                    return Err(ExprError::new(ExprErrorKind::UnexpectedEnd, self.end_pos(), ""));
                }
                self.reduce_to_bracket()?;
                if !self.pending.is_empty() {
                    return Err(ExprError::new(ExprErrorKind::UnexpectedEnd, self.end_pos(), "("));
                }
                return self.pop_operand();
            };
            seen_any = true;
            if expect_operand {
                match t.tok {
                    Tok::Num(v) => {
                        let id = self.graph.constant(v);
                        self.operands.push(id);
                        expect_operand = false;
                    }
                    Tok::Ident => {
                        let is_call = matches!(self.lexer.peek(), Ok(Some(n)) if n.tok == Tok::LParen);
                        if is_call {
                            let Some(f) = Builtin::lookup(t.text) else {
                                return Err(ExprError::new(ExprErrorKind::UnknownFunction, t.pos, t.text));
                            };
                            self.push(Pending::Call { f, name: t.text, pos: t.pos, args: 0 }, &t)?;
                            self.lexer.next()?;
                            call_opened = true;
                        } else {
                            let id = self.resolve(&t)?;
                            self.operands.push(id);
                            expect_operand = false;
                        }
                    }
                    Tok::LParen => self.push(Pending::Paren, &t)?,
                    Tok::Minus => self.push(Pending::Neg, &t)?,
                    Tok::Plus => self.push(Pending::Plus, &t)?,
                    Tok::RParen if just_opened => {
                        // `f()`: every function takes arguments, so this reports the arity.
                        let Some(Pending::Call { f, name, pos, .. }) = self.pending.pop() else {
                            return Err(unexpected(&t));
                        };
                        self.finish_call(f, name, pos, 0)?;
                        expect_operand = false;
                    }
                    _ => return Err(unexpected(&t)),
                }
            } else {
                let op = match t.tok {
                    Tok::Plus => Some(BinOp::Add),
                    Tok::Minus => Some(BinOp::Sub),
                    Tok::Star => Some(BinOp::Mul),
                    Tok::Slash => Some(BinOp::Div),
                    Tok::Caret => Some(BinOp::Pow),
                    _ => None,
                };
                if let Some(op) = op {
                    let prec = op.precedence();
                    let left_assoc = op != BinOp::Pow;
                    while let Some(top) = self.pending.last().and_then(Pending::precedence) {
                        if top > prec || (top == prec && left_assoc) {
                            self.reduce()?;
                        } else {
                            break;
                        }
                    }
                    self.push(Pending::Binary(op), &t)?;
                    expect_operand = true;
                    continue;
                }
                match t.tok {
                    Tok::RParen | Tok::Comma => {
                        self.reduce_to_bracket()?;
                        match self.pending.pop() {
                            Some(Pending::Call { f, name, pos, args }) if t.tok == Tok::RParen => {
                                self.finish_call(f, name, pos, args + 1)?;
                            }
                            Some(Pending::Call { f, name, pos, args }) => {
                                self.pending.push(Pending::Call { f, name, pos, args: args + 1 });
                                expect_operand = true;
                            }
                            Some(Pending::Paren) if t.tok == Tok::RParen => {}
                            _ => return Err(unexpected(&t)),
                        }
                    }
                    _ => return Err(unexpected(&t)),
                }
            }
        }
    }
}
