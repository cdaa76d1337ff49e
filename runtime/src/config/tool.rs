//! A tool's table of a loop set (`[mavlink]`): the runtime keeps it raw, and the tool that
//! owns it, registered with the binary (`Registry::with_tool_table`), reads it, checks it
//! with the rest of the set (each problem naming its field and the fix, before any process
//! starts), says which processes of its own a run starts for it, and renders its summaries
//! in the report. The runtime knows a table's key and nothing of its fields; a binary built
//! without the tool refuses the table, naming the feature to enable.
//!
//! The registry hands its tools' tables here when it is installed (`install`): the config
//! that validates a set does not reach back to the registry.

use super::{LoopSet, Resolved};
use std::sync::OnceLock;

/// A tool that owns a table of a loop set.
#[derive(Clone, Copy, Debug)]
pub struct ToolTable {
    /// The table's key in a loop set ("mavlink").
    pub key: &'static str,
    /// What one of its processes is, for messages ("the MAVLink bridge").
    pub what: &'static str,
    /// Every problem of the table, each naming its field (`mavlink.bind: ...`) and the fix:
    /// the table as written, the set, the run's topics.
    pub check: fn(table: &toml::Value, set: &LoopSet, topics: &[&str]) -> Vec<String>,
    /// Subscriber slots on every topic (and control publishers) its processes take beyond
    /// the one `config::TOOL_SUBSCRIBERS` keeps for each tool (a MAVLink bridge per further
    /// vehicle).
    pub extra_subscribers: fn(table: &toml::Value) -> usize,
    /// The processes a run of the resolved set (this host's) starts for the table, before
    /// the loops (each a subscriber of the topics it reads and a publisher of the control
    /// topic). A table that does not parse has none (`check` says why).
    pub processes: fn(table: &toml::Value, resolved: &Resolved) -> Vec<ToolProcess>,
    /// The keys its processes' summaries take in the report (see `ToolProcess`).
    pub report_keys: &'static [&'static str],
    /// The report's sections (markdown, each from its `## ` title) of what the report holds
    /// under one of its `report_keys`.
    pub render: fn(report_key: &str, value: &serde_json::Value) -> String,
}

/// A process a tool's table starts: `<exe> <command> <args> --run DIR`, which says `ready`
/// once it reads its topics, ends when its standard input closes, and leaves its summary
/// (JSON with a `problems` list) in `summary_file` of the run directory. The report holds
/// the summary under `report_key`, or under `report_key`'s `part` when the process is one
/// part of several (a bridge per further vehicle).
#[derive(Clone, Debug, PartialEq)]
pub struct ToolProcess {
    pub command: &'static str,
    pub args: Vec<String>,
    pub summary_file: String,
    /// Who it is in the report's warnings ("mavlink", "mavlink (vehicle b)").
    pub label: String,
    pub report_key: &'static str,
    pub part: Option<String>,
    /// In lockstep the run cannot go on without it (simulated time waits for it at the
    /// start barrier): one that does not start stops the run before any loop starts.
    pub lockstep_needs_it: bool,
}

static INSTALLED: OnceLock<Vec<ToolTable>> = OnceLock::new();

/// Makes `tables` the tools of this process (the registry's install does, once; a later
/// call changes nothing).
pub fn install(tables: &[ToolTable]) {
    INSTALLED.get_or_init(|| tables.to_vec());
}

/// Table `key` as its tool's type `T`, or why it does not read (a field the table does not
/// have, a value of the wrong type), naming the table and where its fields are documented
/// (`docs/<key>.md`).
pub fn read_table<T: serde::de::DeserializeOwned>(
    key: &str,
    table: &toml::Value,
) -> Result<T, String> {
    T::deserialize(table.clone()).map_err(|e| {
        format!(
            "{key}: {}; docs/{key}.md lists the table's fields",
            e.to_string().trim_end()
        )
    })
}

/// The installed tools' tables; none before a registry is installed (a runtime alone
/// knows no tool).
pub fn installed() -> &'static [ToolTable] {
    INSTALLED.get().map_or(&[], Vec::as_slice)
}

/// The installed tool table of `key`, if this executable has its tool.
pub fn table(key: &str) -> Option<ToolTable> {
    installed().iter().find(|t| t.key == key).copied()
}

/// The tables of `set` that a tool owns (every key beyond the set's own tables), with
/// their raw values.
pub fn tables_of(set: &LoopSet) -> Vec<(&str, &toml::Value)> {
    set.tools.iter().map(|(k, v)| (k.as_str(), v)).collect()
}

/// The keys of the tools that come with flightloop, each behind the cargo feature of its
/// name: a binary built without one refuses its table naming the feature.
pub const FLIGHTLOOP_TOOLS: &[&str] = &["foxglove", "mavlink", "zenoh"];

/// The processes the tables of `r` start, with their tool, in the order of the tables;
/// none for a table whose tool this executable does not have.
pub fn processes_of(r: &Resolved) -> Vec<(ToolTable, ToolProcess)> {
    tables_of(&r.set)
        .into_iter()
        .filter_map(|(key, v)| Some((table(key)?, v)))
        .flat_map(|(t, v)| (t.processes)(v, r).into_iter().map(move |p| (t, p)))
        .collect()
}

/// The subscriber slots the tools' processes of `set` take beyond `TOOL_SUBSCRIBERS`.
pub fn extra_subscribers(set: &LoopSet) -> usize {
    tables_of(set)
        .into_iter()
        .filter_map(|(key, v)| Some((table(key)?.extra_subscribers)(v)))
        .sum()
}

/// The problems of the tables of `set`: each tool's own check, or the table refused when
/// this executable has no tool for it.
pub fn problems(set: &LoopSet, topics: &[&str]) -> Vec<String> {
    let mut p = vec![];
    for (key, v) in tables_of(set) {
        match table(key) {
            Some(t) => p.extend((t.check)(v, set, topics)),
            None if FLIGHTLOOP_TOOLS.contains(&key) => p.push(format!(
                "{key}: this executable has no tool that reads [{key}]; build it with flightloop's {key:?} feature, or remove the table"
            )),
            None => p.push(format!(
                "{key}: not a table of a loop set: its own are [run], [topic.<name>], [[loop]], [[fault]] and [[param]], and this executable's tools read {}; check the spelling, or register the tool that reads [{key}] (Registry::with_tool_table)",
                match installed().is_empty() {
                    true => "none".to_string(),
                    false => installed()
                        .iter()
                        .map(|t| format!("[{}]", t.key))
                        .collect::<Vec<_>>()
                        .join(", "),
                }
            )),
        }
    }
    p
}

/// The report's sections of what it holds under `report_key`: the rendering of the tool
/// whose key it is, or (an executable without that tool rebuilding a report) the JSON as
/// it is.
pub fn render(report_key: &str, value: &serde_json::Value) -> String {
    let tool = installed()
        .iter()
        .find(|t| t.report_keys.contains(&report_key));
    match tool {
        Some(t) => (t.render)(report_key, value),
        None => format!(
            "\n## {report_key}\n\nThis executable has no tool that reads it; as written:\n\n```json\n{}\n```\n",
            serde_json::to_string_pretty(value).unwrap_or_default()
        ),
    }
}

/// The `problems` of a summary, with `more` added (a summary that is not a JSON object
/// becomes one holding only the problems).
pub fn add_problems(summary: &mut serde_json::Value, more: Vec<String>) {
    if !summary.is_object() {
        *summary = serde_json::json!({});
    }
    let list = summary
        .as_object_mut()
        .expect("an object")
        .entry("problems")
        .or_insert_with(|| serde_json::json!([]));
    if !list.is_array() {
        *list = serde_json::json!([]);
    }
    let list = list.as_array_mut().expect("an array");
    list.extend(more.into_iter().map(serde_json::Value::String));
}

/// The problems a summary lists.
pub fn problems_in(summary: &serde_json::Value) -> Vec<String> {
    summary["problems"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|p| p.as_str().map(str::to_string))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_summarys_problems_are_added_to_whatever_it_was() {
        let mut s = serde_json::json!({"bound": "127.0.0.1:1", "problems": ["late"]});
        add_problems(&mut s, vec!["killed".into()]);
        assert_eq!(problems_in(&s), ["late", "killed"]);
        assert_eq!(s["bound"], "127.0.0.1:1");
        let mut none = serde_json::Value::Null;
        add_problems(&mut none, vec!["never ready".into()]);
        assert_eq!(none, serde_json::json!({"problems": ["never ready"]}));
    }

    #[test]
    fn a_table_without_its_tool_is_refused_naming_the_feature() {
        // No registry is installed in this test binary: no tool is known.
        let set: LoopSet = super::super::parse(
            "[run]\nname = \"t\"\nduration_s = 1.0\n[[loop]]\nname = \"a\"\nkind = \"synthetic\"\nrate_hz = 10\n[mavlink]\nbind = \"x\"\n",
            None,
        )
        .unwrap();
        let p = problems(&set, &[]).join("\n");
        assert!(
            p.contains("mavlink: this executable has no tool that reads [mavlink]; build it with flightloop's \"mavlink\" feature"),
            "{p}"
        );
        assert_eq!(extra_subscribers(&set), 0);
    }

    #[test]
    fn a_key_no_tool_has_is_refused_as_not_a_table_of_a_loop_set() {
        // A misspelt `[run]`, and a user's tool this executable was not given: both are
        // kept as written, and refused naming the set's own tables.
        let set: LoopSet = super::super::parse(
            "[run]\nname = \"t\"\nduration_s = 1.0\n[[loop]]\nname = \"a\"\nkind = \"synthetic\"\nrate_hz = 10\n[rnu]\nx = 1\n[my-logger]\npath = \"x\"\n",
            None,
        )
        .unwrap();
        assert_eq!(
            tables_of(&set).iter().map(|(k, _)| *k).collect::<Vec<_>>(),
            ["my-logger", "rnu"]
        );
        // The run directory's config.toml is the set written again: the tables survive.
        let again = super::super::parse(&toml::to_string(&set).unwrap(), None).unwrap();
        assert_eq!(again, set);
        let p = problems(&set, &[]);
        assert_eq!(p.len(), 2, "{p:?}");
        for (m, key) in p.iter().zip(["my-logger", "rnu"]) {
            assert!(
                m.starts_with(&format!("{key}: not a table of a loop set: its own are [run], [topic.<name>], [[loop]], [[fault]] and [[param]], and this executable's tools read none;")),
                "{m}"
            );
        }
    }
}
