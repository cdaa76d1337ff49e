//! Loop parameters declared per kind: name, type, unit, range, default and meaning.
//!
//! One table per kind serves every reader: `config::validate` (so `check` refuses a bad
//! value before any process starts), `NodeContext::param` in the child (which takes the
//! default from the table, so a default cannot drift from what `kinds` prints), the
//! `kinds` command and the generated parameter reference (`docs/kinds.md`).

use std::fmt::Write as _;

/// The values a parameter takes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamType {
    /// A finite real in `range`.
    Real(Range),
    /// An integer in `lo..=hi`.
    Int { lo: i64, hi: i64 },
    /// `true` or `false`.
    Bool,
    /// One of the listed words.
    Choice(&'static [&'static str]),
    /// A name or a path (a vehicle), checked by the kind that opens it.
    Text,
    /// `len` finite reals, each in `range`.
    Vector { len: usize, range: Range },
    /// At most `max` points of `dim` finite reals each, every coordinate in `range`.
    Points {
        dim: usize,
        max: usize,
        range: Range,
    },
}

/// A range of reals: `lo <= x <= hi`, or `lo < x <= hi` when `open_lo`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
    pub open_lo: bool,
}

impl Range {
    /// `lo <= x <= hi`.
    pub const fn closed(lo: f64, hi: f64) -> Self {
        Range {
            lo,
            hi,
            open_lo: false,
        }
    }

    /// `0 < x <= hi`.
    pub const fn positive(hi: f64) -> Self {
        Range {
            lo: 0.0,
            hi,
            open_lo: true,
        }
    }

    /// Whether `x` is finite and inside.
    pub fn contains(&self, x: f64) -> bool {
        x.is_finite()
            && x <= self.hi
            && if self.open_lo {
                x > self.lo
            } else {
                x >= self.lo
            }
    }

    pub fn describe(&self, name: &str) -> String {
        format!(
            "{} {} {name} <= {}",
            fmt_num(self.lo),
            if self.open_lo { "<" } else { "<=" },
            fmt_num(self.hi)
        )
    }
}

fn fmt_num(x: f64) -> String {
    if x != 0.0 && (x.abs() >= 1e5 || x.abs() < 1e-3) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// One declared parameter of a loop kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    pub name: &'static str,
    pub ty: ParamType,
    /// Unit of the value (`""` for none).
    pub unit: &'static str,
    /// The default as a TOML value (`""`: no fixed default, `doc` says what the kind does
    /// without it, e.g. a default that depends on the vehicle).
    pub default: &'static str,
    pub doc: &'static str,
    /// Changeable while the loop runs (`flightloop param set`, `[[param]]` in the config):
    /// a real the law applies at its next release. Set with [`ParamSpec::live`].
    pub live: bool,
}

impl ParamSpec {
    /// A real in `range`.
    pub const fn real(
        name: &'static str,
        range: Range,
        unit: &'static str,
        default: &'static str,
        doc: &'static str,
    ) -> Self {
        ParamSpec {
            name,
            ty: ParamType::Real(range),
            unit,
            default,
            doc,
            live: false,
        }
    }

    /// Any parameter (`ty` given in full).
    pub const fn of(
        name: &'static str,
        ty: ParamType,
        unit: &'static str,
        default: &'static str,
        doc: &'static str,
    ) -> Self {
        ParamSpec {
            name,
            ty,
            unit,
            default,
            doc,
            live: false,
        }
    }

    /// The same parameter, changeable while the loop runs (reals only: checked when the
    /// kinds are registered).
    pub const fn live(mut self) -> Self {
        self.live = true;
        self
    }

    /// The range of a live real.
    pub fn live_range(&self) -> Option<Range> {
        match (self.live, self.ty) {
            (true, ParamType::Real(r)) => Some(r),
            _ => None,
        }
    }

    /// The declared default, parsed (None when the kind has no fixed default).
    pub fn default_value(&self) -> Option<toml::Value> {
        if self.default.is_empty() {
            return None;
        }
        let t: toml::Table = toml::from_str(&format!("v = {}", self.default)).ok()?;
        t.get("v").cloned()
    }

    /// Checks `v` against the declaration; the error says what is wrong and what to give.
    pub fn check(&self, v: &toml::Value) -> Result<(), String> {
        let n = self.name;
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        let shown = short(v);
        match self.ty {
            ParamType::Real(r) => match real(v) {
                None => Err(format!(
                    "{shown} is not a number; give a number ({})",
                    r.describe(n)
                )),
                Some(x) if !r.contains(x) => Err(format!(
                    "{shown}{unit} is out of range; give {}{unit}",
                    r.describe(n)
                )),
                Some(_) => Ok(()),
            },
            ParamType::Int { lo, hi } => match v {
                toml::Value::Integer(i) if (lo..=hi).contains(i) => Ok(()),
                toml::Value::Integer(_) => Err(format!(
                    "{shown} is out of range; give an integer {lo} <= {n} <= {hi}"
                )),
                _ => Err(format!(
                    "{shown} is not an integer; give an integer {lo} <= {n} <= {hi}"
                )),
            },
            ParamType::Bool => match v {
                toml::Value::Boolean(_) => Ok(()),
                _ => Err(format!("{shown} is not a boolean; give true or false")),
            },
            ParamType::Choice(words) => match v {
                toml::Value::String(s) if words.contains(&s.as_str()) => Ok(()),
                _ => Err(format!("{shown} is not one of: {}", words.join(", "))),
            },
            ParamType::Text => match v {
                toml::Value::String(s) if !s.is_empty() => Ok(()),
                _ => Err(format!("{shown} is not a non-empty string")),
            },
            ParamType::Vector { len, range } => {
                if reals_in(v, len, range) {
                    Ok(())
                } else {
                    Err(format!(
                        "{shown}: give an array of {len} numbers, each {}{unit}",
                        range.describe("x")
                    ))
                }
            }
            ParamType::Points { dim, max, range } => {
                let toml::Value::Array(a) = v else {
                    return Err(format!(
                        "{shown}: give an array of [{}] points",
                        vec!["x"; dim].join(", ")
                    ));
                };
                if a.len() > max {
                    return Err(format!("{} points: give at most {max}", a.len()));
                }
                for (i, p) in a.iter().enumerate() {
                    if !reals_in(p, dim, range) {
                        return Err(format!(
                            "point {i} = {}: give {dim} numbers, each {}{unit}",
                            short(p),
                            range.describe("x")
                        ));
                    }
                }
                Ok(())
            }
        }
    }

    /// The type and range in words (for `kinds` and the reference).
    pub fn describe_type(&self) -> String {
        match self.ty {
            ParamType::Real(r) => r.describe("x"),
            ParamType::Int { lo, hi: i64::MAX } => format!("integer >= {lo}"),
            ParamType::Int { lo, hi } => format!("integer {lo} <= x <= {hi}"),
            ParamType::Bool => "boolean".into(),
            ParamType::Choice(w) => format!("one of {}", w.join(", ")),
            ParamType::Text => "name or path".into(),
            ParamType::Vector { len, range } => {
                format!("[{len} numbers], each {}", range.describe("x"))
            }
            ParamType::Points { dim, max, range } => format!(
                "up to {max} points of {dim}, each coordinate {}",
                range.describe("x")
            ),
        }
    }
}

/// A number as a real (an integer is one).
fn real(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Whether `v` is an array of `len` numbers, each inside `range`.
fn reals_in(v: &toml::Value, len: usize, range: Range) -> bool {
    match v {
        toml::Value::Array(a) if a.len() == len => {
            a.iter().all(|x| real(x).is_some_and(|x| range.contains(x)))
        }
        _ => false,
    }
}

/// A value as an error shows it (long arrays cut).
fn short(v: &toml::Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!("{}...", &s[..s.floor_char_boundary(57)])
    } else {
        s
    }
}

/// Problems of `params` against `specs`: unknown names (with the known ones) and values
/// outside their declaration, each as `params.<name>: <what>`.
pub fn problems(kind: &str, specs: &[ParamSpec], params: &toml::Table) -> Vec<String> {
    let mut p = vec![];
    for (k, v) in params {
        match specs.iter().find(|s| s.name == k) {
            None => p.push(format!(
                "params.{k}: kind {kind:?} has no such parameter; it takes: {}",
                if specs.is_empty() {
                    "none".to_string()
                } else {
                    specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                }
            )),
            Some(s) => {
                if let Err(e) = s.check(v) {
                    p.push(format!("params.{k}: {e}"));
                }
            }
        }
    }
    p
}

/// The parameter table of one kind as Markdown rows; "(live)" marks the parameters that
/// `flightloop param set` and `[[param]]` change while the loop runs.
pub fn markdown_table(specs: &[ParamSpec]) -> String {
    if specs.is_empty() {
        return "No parameters.\n".into();
    }
    let mut s = String::from(
        "| parameter | type and range | unit | default | meaning |\n|---|---|---|---|---|\n",
    );
    for p in specs {
        let _ = writeln!(
            s,
            "| `{}`{} | {} | {} | {} | {} |",
            p.name,
            if p.live { " (live)" } else { "" },
            p.describe_type(),
            p.unit,
            if p.default.is_empty() {
                "see meaning".to_string()
            } else {
                format!("`{}`", p.default)
            },
            p.doc
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(s: &str) -> toml::Value {
        let t: toml::Table = toml::from_str(&format!("v = {s}")).unwrap();
        t["v"].clone()
    }

    #[test]
    fn a_real_is_checked_for_type_finiteness_and_range() {
        let s = ParamSpec::real("kp", Range::positive(10.0), "1/s", "0.8", "gain");
        assert!(s.check(&v("0.8")).is_ok());
        assert!(s.check(&v("3")).is_ok(), "an integer is a real");
        let e = s.check(&v("0.0")).unwrap_err();
        assert!(
            e.contains("out of range") && e.contains("0 < kp <= 10"),
            "{e}"
        );
        assert!(s.check(&v("nan")).is_err());
        assert!(s.check(&v("inf")).is_err());
        let e = s.check(&v("\"fifty\"")).unwrap_err();
        assert!(e.contains("not a number"), "{e}");
        assert!(s.check(&v("10.0")).is_ok(), "the upper bound is inside");
        assert!(s.check(&v("10.000001")).is_err());
    }

    #[test]
    fn vectors_and_points_are_checked_element_by_element() {
        let s = ParamSpec::of(
            "p0",
            ParamType::Vector {
                len: 3,
                range: Range::closed(-1e4, 1e4),
            },
            "m",
            "[0.0, 0.0, -10.0]",
            "",
        );
        assert!(s.check(&v("[1, 2, 3]")).is_ok());
        assert!(s.check(&v("[1, 2]")).is_err());
        assert!(s.check(&v("[1, 2, 1e9]")).is_err());
        assert!(s.check(&v("[1, 2, \"x\"]")).is_err());
        let w = ParamSpec::of(
            "waypoints",
            ParamType::Points {
                dim: 2,
                max: 2,
                range: Range::closed(-10.0, 10.0),
            },
            "m",
            "[]",
            "",
        );
        assert!(w.check(&v("[[1, 2], [3, 4]]")).is_ok());
        assert!(w.check(&v("[]")).is_ok());
        let e = w.check(&v("[[1, 2], [3, 4], [5, 6]]")).unwrap_err();
        assert!(e.contains("at most 2"), "{e}");
        let e = w.check(&v("[[1, 2], [3]]")).unwrap_err();
        assert!(e.contains("point 1"), "{e}");
    }

    #[test]
    fn unknown_names_list_the_known_ones() {
        let specs = [ParamSpec::real(
            "kp",
            Range::closed(0.0, 1.0),
            "",
            "0.5",
            "",
        )];
        let t: toml::Table = toml::from_str("kq = 0.3\nkp = 2.0").unwrap();
        let p = problems("k", &specs, &t);
        assert_eq!(p.len(), 2, "{p:?}");
        assert!(p
            .iter()
            .any(|e| e.starts_with("params.kq: kind \"k\" has no such parameter; it takes: kp")));
        assert!(p
            .iter()
            .any(|e| e.starts_with("params.kp: 2.0 is out of range")));
    }

    #[test]
    fn defaults_parse_as_toml() {
        let s = ParamSpec::real("kp", Range::closed(0.0, 1.0), "", "0.5", "");
        assert_eq!(s.default_value(), Some(toml::Value::Float(0.5)));
        let s = ParamSpec::of("law", ParamType::Choice(&["a", "b"]), "", "\"a\"", "");
        assert_eq!(s.default_value(), Some(toml::Value::String("a".into())));
        let s = ParamSpec::real("va", Range::closed(0.0, 1.0), "", "", "");
        assert_eq!(s.default_value(), None);
    }
}
