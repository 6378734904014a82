//! URScript subset (sans-IO): splitting a script byte stream into programs, and parsing the
//! programs cellguard sends and the simulator runs (`ur-protocols.md` §3.3, §6).
//!
//! A program is `def name(): … end` (or `sec`), or one bare line taken as a one-line program.
//! The grammar is a deliberate subset: calls with positional and named arguments, number,
//! boolean, string and list literals, `p[..]` poses, `+ - * /`, and `while … end` loops.
//! Everything else is a syntax error with a line and column, which the simulator reports on the
//! primary interface as a controller does. [`Value`] formatting is used by cellguard to write
//! programs, so what it sends is what this parser reads.

use std::fmt::Write as _;

/// Largest program the splitter buffers (the ur-rtde control script is about 42 kB).
pub const MAX_PROGRAM_LEN: usize = 1 << 20;

/// A syntax error.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("syntax error on line {line}, column {column}: {message}")]
pub struct ParseError {
    /// 1-based line in the program text.
    pub line: u32,
    /// 1-based column.
    pub column: u32,
    /// What is wrong.
    pub message: String,
}

/// Whether a program is a main program or a secondary (`sec`) program.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramKind {
    /// `def` or a one-line program: replaces the running program.
    Main,
    /// `sec`: runs beside the main program and cannot move the arm.
    Secondary,
}

/// A parsed program.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    /// Function name of `def name():`, `None` for a one-line program.
    pub name: Option<String>,
    /// Main or secondary.
    pub kind: ProgramKind,
    /// Statements in order.
    pub body: Vec<Stmt>,
}

/// A statement.
#[derive(Debug, Clone, PartialEq)]
pub enum Stmt {
    /// A function call.
    Call {
        /// The call.
        call: Call,
        /// 1-based line.
        line: u32,
    },
    /// `while cond: … end`.
    While {
        /// Loop condition.
        cond: Expr,
        /// Loop body.
        body: Vec<Stmt>,
        /// 1-based line.
        line: u32,
    },
}

/// A call `name(args)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    /// Function name.
    pub name: String,
    /// Arguments in order.
    pub args: Vec<Arg>,
}

/// One argument, positional or `name=value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Arg {
    /// Keyword, when given.
    pub name: Option<String>,
    /// Value.
    pub value: Expr,
}

/// An expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    /// Number literal.
    Number(f64),
    /// `True` / `False`.
    Bool(bool),
    /// String literal.
    Str(String),
    /// `[a, b, …]`.
    List(Vec<Expr>),
    /// `p[x, y, z, rx, ry, rz]`.
    Pose(Vec<Expr>),
    /// A name such as `pi`.
    Ident(String),
    /// `-e`.
    Neg(Box<Expr>),
    /// `a op b`.
    Binary(Box<Expr>, BinOp, Box<Expr>),
    /// A call used as a value, e.g. `d2r(30)`.
    Call(Call),
}

/// Arithmetic operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    /// `+`.
    Add,
    /// `-`.
    Sub,
    /// `*`.
    Mul,
    /// `/`.
    Div,
}

/// An evaluated value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Number.
    Number(f64),
    /// Boolean.
    Bool(bool),
    /// String.
    Str(String),
    /// List of values.
    List(Vec<Value>),
    /// Pose `p[…]`.
    Pose(Vec<f64>),
}

/// Why an expression cannot be evaluated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EvalError {
    /// Unknown variable.
    #[error("variable '{0}' is not defined")]
    UnknownName(String),
    /// Unknown function in an expression.
    #[error("function '{0}' is not defined")]
    UnknownFunction(String),
    /// Wrong operand types.
    #[error("type error: {0}")]
    Type(&'static str),
}

impl Expr {
    /// Evaluates a constant expression (`pi`, `d2r`, `r2d` and arithmetic).
    pub fn eval(&self) -> Result<Value, EvalError> {
        Ok(match self {
            Expr::Number(n) => Value::Number(*n),
            Expr::Bool(b) => Value::Bool(*b),
            Expr::Str(s) => Value::Str(s.clone()),
            Expr::List(items) => {
                Value::List(items.iter().map(Expr::eval).collect::<Result<_, _>>()?)
            }
            Expr::Pose(items) => Value::Pose(
                items
                    .iter()
                    .map(|e| e.eval()?.as_number().ok_or(EvalError::Type("pose element")))
                    .collect::<Result<_, _>>()?,
            ),
            Expr::Ident(name) => match name.as_str() {
                "pi" => Value::Number(std::f64::consts::PI),
                _ => return Err(EvalError::UnknownName(name.clone())),
            },
            Expr::Neg(e) => {
                Value::Number(-e.eval()?.as_number().ok_or(EvalError::Type("negation"))?)
            }
            Expr::Binary(a, op, b) => {
                let a = a.eval()?.as_number().ok_or(EvalError::Type("arithmetic"))?;
                let b = b.eval()?.as_number().ok_or(EvalError::Type("arithmetic"))?;
                Value::Number(match op {
                    BinOp::Add => a + b,
                    BinOp::Sub => a - b,
                    BinOp::Mul => a * b,
                    BinOp::Div => a / b,
                })
            }
            Expr::Call(call) => {
                let arg = |i: usize| -> Result<f64, EvalError> {
                    call.args
                        .get(i)
                        .ok_or(EvalError::Type("missing argument"))?
                        .value
                        .eval()?
                        .as_number()
                        .ok_or(EvalError::Type("number expected"))
                };
                match call.name.as_str() {
                    "d2r" => Value::Number(arg(0)?.to_radians()),
                    "r2d" => Value::Number(arg(0)?.to_degrees()),
                    _ => return Err(EvalError::UnknownFunction(call.name.clone())),
                }
            }
        })
    }
}

impl Value {
    /// The number, if this is one (booleans count as 0/1 like URScript).
    pub fn as_number(&self) -> Option<f64> {
        match self {
            Value::Number(n) => Some(*n),
            Value::Bool(b) => Some(f64::from(u8::from(*b))),
            _ => None,
        }
    }

    /// Truthiness for loop conditions.
    pub fn truthy(&self) -> bool {
        match self {
            Value::Bool(b) => *b,
            Value::Number(n) => *n != 0.0,
            _ => true,
        }
    }

    /// A list of six numbers (joint vector), if this is one.
    pub fn as_joints(&self) -> Option<[f64; 6]> {
        let Value::List(items) = self else {
            return None;
        };
        if items.len() != 6 {
            return None;
        }
        let mut q = [0.0; 6];
        for (slot, item) in q.iter_mut().zip(items) {
            *slot = item.as_number()?;
        }
        Some(q)
    }
}

/// Formats a number the way cellguard writes it into scripts: always finite, round-trip exact.
pub fn format_number(x: f64) -> String {
    if x.is_finite() {
        format!("{x:?}")
    } else {
        "0.0".to_owned()
    }
}

/// Formats a joint vector `[a, b, …]`.
pub fn format_joints(q: &[f64; 6]) -> String {
    let mut s = String::from("[");
    for (i, x) in q.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        s.push_str(&format_number(*x));
    }
    s.push(']');
    s
}

/// Quotes a string literal (quotes and backslashes are replaced, URScript has no escapes).
pub fn quote(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        out.push(if c == '"' || c == '\\' || c.is_control() {
            '\''
        } else {
            c
        });
    }
    out.push('"');
    out
}

/// Splits a byte stream from a script port into complete program texts: a `def`/`sec` block up
/// to its matching `end`, or one bare line.
#[derive(Debug, Default)]
pub struct ScriptSplitter {
    buf: Vec<u8>,
    pending: String,
    depth: u32,
}

/// Why the splitter gave up on the stream.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SplitError {
    /// More than [`MAX_PROGRAM_LEN`] bytes without a complete program.
    #[error("program longer than {MAX_PROGRAM_LEN} bytes")]
    TooLong,
}

impl ScriptSplitter {
    /// A splitter with nothing buffered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; returns every program completed by them.
    pub fn push(&mut self, bytes: &[u8]) -> Result<Vec<String>, SplitError> {
        self.buf.extend_from_slice(bytes);
        let mut done = Vec::new();
        while let Some(pos) = self.buf.iter().position(|&b| b == b'\n') {
            let line_bytes: Vec<u8> = self.buf.drain(..=pos).collect();
            let line = String::from_utf8_lossy(&line_bytes).into_owned();
            let code = strip_comment(&line).trim().to_owned();
            if self.depth == 0 {
                if code.is_empty() {
                    continue;
                }
                if opens_block(&code) {
                    self.depth = 1;
                    self.pending.push_str(&line);
                    continue;
                }
                done.push(line.trim_end().to_owned());
                continue;
            }
            self.pending.push_str(&line);
            if opens_block(&code) {
                self.depth += 1;
            } else if code == "end" {
                self.depth -= 1;
                if self.depth == 0 {
                    done.push(std::mem::take(&mut self.pending));
                }
            }
            if self.pending.len() > MAX_PROGRAM_LEN {
                self.reset();
                return Err(SplitError::TooLong);
            }
        }
        if self.buf.len() > MAX_PROGRAM_LEN {
            self.reset();
            return Err(SplitError::TooLong);
        }
        Ok(done)
    }

    fn reset(&mut self) {
        self.buf.clear();
        self.pending.clear();
        self.depth = 0;
    }
}

fn strip_comment(line: &str) -> &str {
    // A '#' inside a string literal does not start a comment.
    let mut in_str = false;
    for (i, c) in line.char_indices() {
        match c {
            '"' => in_str = !in_str,
            '#' if !in_str => return &line[..i],
            _ => {}
        }
    }
    line
}

fn opens_block(code: &str) -> bool {
    let first = code
        .split(|c: char| !c.is_alphanumeric() && c != '_')
        .next()
        .unwrap_or("");
    code.ends_with(':') && matches!(first, "def" | "sec" | "while" | "if" | "thread" | "for")
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Num(f64),
    Str(String),
    Sym(char),
}

fn tokenize(line: &str, line_no: u32) -> Result<Vec<(Tok, u32)>, ParseError> {
    let chars: Vec<char> = line.chars().collect();
    let mut toks = Vec::new();
    let mut i = 0;
    let err = |col: usize, message: &str| ParseError {
        line: line_no,
        column: u32::try_from(col + 1).unwrap_or(u32::MAX),
        message: message.to_owned(),
    };
    while i < chars.len() {
        let c = chars[i];
        let col = u32::try_from(i + 1).unwrap_or(u32::MAX);
        if c.is_whitespace() {
            i += 1;
        } else if c == '#' {
            break;
        } else if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            toks.push((Tok::Ident(chars[start..i].iter().collect()), col));
        } else if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit))
        {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                i += 1;
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                i += 1;
                if i < chars.len() && (chars[i] == '-' || chars[i] == '+') {
                    i += 1;
                }
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
            }
            let text: String = chars[start..i].iter().collect();
            let n: f64 = text.parse().map_err(|_| err(start, "bad number"))?;
            toks.push((Tok::Num(n), col));
        } else if c == '"' || c == '\'' {
            let start = i;
            i += 1;
            let s_start = i;
            while i < chars.len() && chars[i] != c {
                i += 1;
            }
            if i >= chars.len() {
                return Err(err(start, "unterminated string"));
            }
            toks.push((Tok::Str(chars[s_start..i].iter().collect()), col));
            i += 1;
        } else if "()[],:=+-*/".contains(c) {
            toks.push((Tok::Sym(c), col));
            i += 1;
        } else {
            return Err(err(i, &format!("unexpected character '{c}'")));
        }
    }
    Ok(toks)
}

struct LineParser {
    toks: Vec<(Tok, u32)>,
    pos: usize,
    line: u32,
    end_col: u32,
}

impl LineParser {
    fn err(&self, message: impl Into<String>) -> ParseError {
        let column = self.toks.get(self.pos).map_or(self.end_col, |t| t.1);
        ParseError {
            line: self.line,
            column,
            message: message.into(),
        }
    }
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos).map(|t| &t.0)
    }
    fn peek2(&self) -> Option<&Tok> {
        self.toks.get(self.pos + 1).map(|t| &t.0)
    }
    fn next(&mut self) -> Option<Tok> {
        let t = self.toks.get(self.pos).map(|t| t.0.clone());
        self.pos += 1;
        t
    }
    fn eat(&mut self, c: char) -> bool {
        if self.peek() == Some(&Tok::Sym(c)) {
            self.pos += 1;
            true
        } else {
            false
        }
    }
    fn expect(&mut self, c: char) -> Result<(), ParseError> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(self.err(format!("expected '{c}'")))
        }
    }
    fn at_end(&self) -> bool {
        self.pos >= self.toks.len()
    }

    fn expr(&mut self, depth: u32) -> Result<Expr, ParseError> {
        if depth > 64 {
            return Err(self.err("expression nested too deeply"));
        }
        let mut lhs = self.term(depth)?;
        loop {
            let op = match self.peek() {
                Some(Tok::Sym('+')) => BinOp::Add,
                Some(Tok::Sym('-')) => BinOp::Sub,
                _ => return Ok(lhs),
            };
            self.pos += 1;
            let rhs = self.term(depth)?;
            lhs = Expr::Binary(Box::new(lhs), op, Box::new(rhs));
        }
    }

    fn term(&mut self, depth: u32) -> Result<Expr, ParseError> {
        let mut lhs = self.unary(depth)?;
        loop {
            let op = match self.peek() {
                Some(Tok::Sym('*')) => BinOp::Mul,
                Some(Tok::Sym('/')) => BinOp::Div,
                _ => return Ok(lhs),
            };
            self.pos += 1;
            let rhs = self.unary(depth)?;
            lhs = Expr::Binary(Box::new(lhs), op, Box::new(rhs));
        }
    }

    fn unary(&mut self, depth: u32) -> Result<Expr, ParseError> {
        if depth > 64 {
            return Err(self.err("expression nested too deeply"));
        }
        if self.eat('-') {
            return Ok(Expr::Neg(Box::new(self.unary(depth + 1)?)));
        }
        if self.eat('+') {
            return self.unary(depth + 1);
        }
        self.atom(depth)
    }

    fn list(&mut self, depth: u32) -> Result<Vec<Expr>, ParseError> {
        let mut items = Vec::new();
        if self.eat(']') {
            return Ok(items);
        }
        loop {
            items.push(self.expr(depth + 1)?);
            if self.eat(']') {
                return Ok(items);
            }
            self.expect(',')?;
        }
    }

    fn atom(&mut self, depth: u32) -> Result<Expr, ParseError> {
        match self.next() {
            Some(Tok::Num(n)) => Ok(Expr::Number(n)),
            Some(Tok::Str(s)) => Ok(Expr::Str(s)),
            Some(Tok::Sym('(')) => {
                let e = self.expr(depth + 1)?;
                self.expect(')')?;
                Ok(e)
            }
            Some(Tok::Sym('[')) => Ok(Expr::List(self.list(depth)?)),
            Some(Tok::Ident(name)) => {
                if name == "p" && self.eat('[') {
                    return Ok(Expr::Pose(self.list(depth)?));
                }
                match name.as_str() {
                    "True" => return Ok(Expr::Bool(true)),
                    "False" => return Ok(Expr::Bool(false)),
                    _ => {}
                }
                if self.eat('(') {
                    Ok(Expr::Call(self.call_args(name, depth)?))
                } else {
                    Ok(Expr::Ident(name))
                }
            }
            _ => {
                self.pos = self.pos.saturating_sub(1);
                Err(self.err("expected an expression"))
            }
        }
    }

    /// After `name(`.
    fn call_args(&mut self, name: String, depth: u32) -> Result<Call, ParseError> {
        let mut args = Vec::new();
        if self.eat(')') {
            return Ok(Call { name, args });
        }
        loop {
            let keyword = match (self.peek(), self.peek2()) {
                (Some(Tok::Ident(k)), Some(Tok::Sym('='))) => Some(k.clone()),
                _ => None,
            };
            if keyword.is_some() {
                self.pos += 2;
            }
            let value = self.expr(depth + 1)?;
            args.push(Arg {
                name: keyword,
                value,
            });
            if self.eat(')') {
                return Ok(Call { name, args });
            }
            self.expect(',')?;
        }
    }
}

enum Line {
    Def(String, ProgramKind),
    While(Expr),
    End,
    Call(Call),
}

fn parse_line(text: &str, line: u32) -> Result<Option<Line>, ParseError> {
    let toks = tokenize(text, line)?;
    if toks.is_empty() {
        return Ok(None);
    }
    let end_col = u32::try_from(text.trim_end().chars().count() + 1).unwrap_or(u32::MAX);
    let mut p = LineParser {
        toks,
        pos: 0,
        line,
        end_col,
    };
    let parsed = match (p.peek().cloned(), p.peek2().cloned()) {
        (Some(Tok::Ident(k)), Some(Tok::Ident(name))) if k == "def" || k == "sec" => {
            p.pos += 2;
            p.expect('(')?;
            p.expect(')')?;
            p.expect(':')?;
            let kind = if k == "def" {
                ProgramKind::Main
            } else {
                ProgramKind::Secondary
            };
            Line::Def(name, kind)
        }
        (Some(Tok::Ident(k)), _) if k == "while" => {
            p.pos += 1;
            let cond = p.expr(0)?;
            p.expect(':')?;
            Line::While(cond)
        }
        (Some(Tok::Ident(k)), None) if k == "end" => {
            p.pos += 1;
            Line::End
        }
        (Some(Tok::Ident(name)), Some(Tok::Sym('('))) => {
            p.pos += 2;
            Line::Call(p.call_args(name, 0)?)
        }
        _ => return Err(p.err("only function calls, while loops and def blocks are supported")),
    };
    if !p.at_end() {
        return Err(p.err("unexpected text after the statement"));
    }
    Ok(Some(parsed))
}

/// An open block while parsing: its loop condition and line (none for the program), and its statements.
type Block = (Option<(Expr, u32)>, Vec<Stmt>);

/// Parses one program text (a `def`/`sec` block or a one-line program).
pub fn parse_program(text: &str) -> Result<Program, ParseError> {
    let mut header: Option<(String, ProgramKind)> = None;
    // Stack of open blocks: (loop condition and line, statements); the bottom is the program.
    let mut stack: Vec<Block> = vec![(None, Vec::new())];
    let mut closed = false;
    let mut last_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = u32::try_from(i + 1).unwrap_or(u32::MAX);
        last_line = line;
        let Some(parsed) = parse_line(raw, line)? else {
            continue;
        };
        let err = |message: &str| ParseError {
            line,
            column: 1,
            message: message.to_owned(),
        };
        if closed {
            return Err(err("text after the end of the program"));
        }
        match parsed {
            Line::Def(name, kind) => {
                if header.is_some() || !stack[0].1.is_empty() {
                    return Err(err("nested or misplaced def"));
                }
                header = Some((name, kind));
            }
            Line::While(cond) => {
                if stack.len() > 32 {
                    return Err(err("loops nested too deeply"));
                }
                stack.push((Some((cond, line)), Vec::new()));
            }
            Line::End => {
                if stack.len() > 1 {
                    let Some((Some((cond, wline)), body)) = stack.pop() else {
                        return Err(err("unbalanced end"));
                    };
                    if let Some(top) = stack.last_mut() {
                        top.1.push(Stmt::While {
                            cond,
                            body,
                            line: wline,
                        });
                    }
                } else if header.is_some() {
                    closed = true;
                } else {
                    return Err(err("'end' without a block"));
                }
            }
            Line::Call(call) => {
                if let Some(top) = stack.last_mut() {
                    top.1.push(Stmt::Call { call, line });
                }
            }
        }
    }
    let missing_end = ParseError {
        line: last_line.max(1),
        column: 1,
        message: "missing 'end'".into(),
    };
    if stack.len() > 1 || (header.is_some() && !closed) {
        return Err(missing_end);
    }
    let body = stack.pop().map(|(_, body)| body).unwrap_or_default();
    if header.is_none() && body.len() > 1 {
        return Err(ParseError {
            line: 2,
            column: 1,
            message: "several statements outside a def".into(),
        });
    }
    let (name, kind) = match header {
        Some((name, kind)) => (Some(name), kind),
        None => (None, ProgramKind::Main),
    };
    Ok(Program { name, kind, body })
}

/// Writes a `def` program; `body` lines are indented by the writer.
pub fn write_def(name: &str, body: &[String]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "def {name}():");
    for line in body {
        let _ = writeln!(s, "  {line}");
    }
    s.push_str("end\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_a_task_program() {
        let text = "def cellguard_task():\n  rtde_set_watchdog(\"input_int_register_24\", 10.0, \"stop\")\n  while True:\n    movej([0.0, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.2, v=0.5)\n    movej([0.5, -1.2, 1.2, -1.57, -1.57, 0.0], a=1.2, v=0.5, t=0, r=0)\n  end\nend\n";
        let p = parse_program(text).unwrap();
        assert_eq!(p.name.as_deref(), Some("cellguard_task"));
        assert_eq!(p.body.len(), 2);
        let Stmt::While { body, .. } = &p.body[1] else {
            panic!("no loop")
        };
        let Stmt::Call { call, line } = &body[0] else {
            panic!("no call")
        };
        assert_eq!((call.name.as_str(), *line), ("movej", 4));
        assert_eq!(
            call.args[0].value.eval().unwrap().as_joints().unwrap()[1],
            -1.57
        );
        assert_eq!(call.args[1].name.as_deref(), Some("a"));
    }

    #[test]
    fn one_liners_and_expressions() {
        let p = parse_program("stopj(2)").unwrap();
        assert_eq!(p.name, None);
        let Stmt::Call { call, .. } = &p.body[0] else {
            panic!()
        };
        assert_eq!(call.args[0].value.eval().unwrap(), Value::Number(2.0));
        let p = parse_program("movej([d2r(90), -pi/2, 0, 0, 1e-1, -.5])").unwrap();
        let Stmt::Call { call, .. } = &p.body[0] else {
            panic!()
        };
        let q = call.args[0].value.eval().unwrap().as_joints().unwrap();
        assert!((q[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((q[1] + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(q[4], 0.1);
        assert_eq!(q[5], -0.5);
    }

    #[test]
    fn syntax_errors_have_positions() {
        let e = parse_program("def a():\n  x = 1\nend\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 3));
        let e = parse_program("def a():\n  movej([1,2)\nend\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(parse_program("def a():\n  sleep(1)\n").is_err());
        assert!(parse_program("textmsg(\"unterminated)").is_err());
    }

    #[test]
    fn splitter_handles_blocks_and_one_liners_across_reads() {
        let mut s = ScriptSplitter::new();
        assert!(
            s.push(b"def a():\n  while True:\n    sleep(1)\n")
                .unwrap()
                .is_empty()
        );
        let out = s
            .push(b"  end\nend\nstopj(2)\n\n# comment\ntextmsg(\"#x\")")
            .unwrap();
        assert_eq!(out.len(), 2);
        assert!(out[0].starts_with("def a():") && out[0].ends_with("end\n"));
        assert_eq!(out[1], "stopj(2)");
        assert_eq!(s.push(b"\n").unwrap(), vec!["textmsg(\"#x\")".to_owned()]);
    }

    #[test]
    fn written_numbers_parse_back_exactly() {
        let q = [0.1, -1.2345678901234567, 1e-9, 3.0, -0.0, 2.5e10];
        let p = parse_program(&format!("movej({})", format_joints(&q))).unwrap();
        let Stmt::Call { call, .. } = &p.body[0] else {
            panic!()
        };
        assert_eq!(call.args[0].value.eval().unwrap().as_joints().unwrap(), q);
    }

    proptest! {
        #[test]
        fn deep_nesting_is_an_error_not_a_stack_overflow(n in 65usize..5000) {
            for text in [format!("f({}1)", "-".repeat(n)), format!("f({}1{})", "(".repeat(n), ")".repeat(n)), format!("f({}1{})", "[".repeat(n), "]".repeat(n))] {
                prop_assert!(parse_program(&text).is_err());
            }
        }

        #[test]
        fn never_panics(text in "[ -~\n]{0,200}") {
            let _ = parse_program(&text).map(|p| {
                for s in &p.body {
                    if let Stmt::Call { call, .. } = s {
                        for a in &call.args { let _ = a.value.eval(); }
                    }
                }
            });
            let mut s = ScriptSplitter::new();
            let _ = s.push(text.as_bytes());
        }

        #[test]
        fn bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let mut s = ScriptSplitter::new();
            if let Ok(progs) = s.push(&bytes) {
                for p in progs { let _ = parse_program(&p); }
            }
        }
    }
}
