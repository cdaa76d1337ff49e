//! The registry of a binary: the loop kinds a loop set may name (each with its ports,
//! parameters and builder) and the sample types its topics may carry, installed once at
//! start-up and read by every command, every loop process and every tool.
//!
//! The kinds and types come from the crates that define them; the runtime only holds them.
//! A sample type ([`TopicType`]) carries its declaration (name, size, float fields, limits)
//! and one entry per tool that handles it: whatever a tool does with a type is generic over
//! it, so the tool's code for the type is made where the type is registered (the binary,
//! which knows its tools) and found here by the tool at run time. No tool matches on a
//! closed list of types, and a user's crate registers its own next to the built-in ones.

use crate::config::{ConfigError, KindInfo};
use crate::msg::{Message, MsgInfo};
use crate::node::Builder;
use crate::report::Outcomes;
use std::any::Any;
use std::sync::{Arc, OnceLock};

/// One sample type: its declaration and each tool's entry for it.
#[derive(Clone)]
pub struct TopicType {
    /// Name (`Message::NAME`), float fields and limits.
    pub info: MsgInfo,
    /// Size of a sample [bytes], header included.
    pub size: usize,
    entries: Vec<Arc<dyn Any + Send + Sync>>,
}

impl std::fmt::Debug for TopicType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicType")
            .field("name", &self.info.name)
            .field("size", &self.size)
            .field("entries", &self.entries.len())
            .finish()
    }
}

impl TopicType {
    /// The declaration of `T`, with no tool's entry yet.
    pub fn of<T: Message>() -> Self {
        Self {
            info: MsgInfo::of::<T>(),
            size: std::mem::size_of::<T>(),
            entries: vec![],
        }
    }

    /// Adds a tool's entry (a struct of that tool's functions, made for this type).
    pub fn with_entry<E: Any + Send + Sync>(mut self, entry: E) -> Self {
        self.entries.push(Arc::new(entry));
        self
    }

    /// The entry of type `E`, if the tool that defines it was registered with this type.
    pub fn entry<E: Any>(&self) -> Option<&E> {
        self.entries.iter().find_map(|e| e.downcast_ref::<E>())
    }
}

/// A set of loop kinds and sample types, and the hook that measures a fault's outcome.
#[derive(Clone, Default)]
pub struct Registry {
    kinds: Vec<(KindInfo, Builder)>,
    topics: Vec<TopicType>,
    outcomes: Option<Outcomes>,
    tools: Vec<crate::config::tool::ToolTable>,
}

impl Registry {
    /// No kinds, no types.
    pub fn new() -> Self {
        Self::default()
    }

    /// Replaces the hook that measures each fault's outcome in a run's report; None leaves
    /// the transport's view alone.
    pub fn with_outcomes(mut self, outcomes: Option<Outcomes>) -> Self {
        self.outcomes = outcomes;
        self
    }

    /// The hook that measures each fault's outcome.
    pub fn outcomes(&self) -> Option<Outcomes> {
        self.outcomes
    }

    /// Adds `kinds` after those already here. A kind whose name is taken would be
    /// ambiguous in a loop set: that is a programming error, and panics naming it.
    pub fn with(mut self, kinds: impl IntoIterator<Item = (KindInfo, Builder)>) -> Self {
        for (k, b) in kinds {
            assert!(
                !self.kinds.iter().any(|(x, _)| x.name == k.name),
                "loop kind {:?} is registered twice; give the new one another name",
                k.name
            );
            self.kinds.push((k, b));
        }
        self
    }

    /// Adds a sample type. A type whose name is taken would be ambiguous on the bus: a
    /// programming error, and panics naming it.
    pub fn with_topic_type(mut self, t: TopicType) -> Self {
        assert!(
            !self.topics.iter().any(|x| x.info.name == t.info.name),
            "sample type {:?} is registered twice; give the new one another name",
            t.info.name
        );
        self.topics.push(t);
        self
    }

    /// Adds the tool that owns loop sets' table `t.key` (see `tool`). Two tools of one
    /// table would be ambiguous: a programming error, and panics naming it.
    pub fn with_tool_table(mut self, t: crate::config::tool::ToolTable) -> Self {
        assert!(
            !self.tools.iter().any(|x| x.key == t.key),
            "a tool of table [{}] is registered twice",
            t.key
        );
        self.tools.push(t);
        self
    }

    /// The tools' tables, in registration order.
    pub fn tool_tables(&self) -> &[crate::config::tool::ToolTable] {
        &self.tools
    }

    /// Every kind, in registration order.
    pub fn kinds(&self) -> &[(KindInfo, Builder)] {
        &self.kinds
    }

    /// Every sample type, in registration order.
    pub fn topics(&self) -> &[TopicType] {
        &self.topics
    }

    /// The sample type named `name` (a `Message::NAME`).
    pub fn topic(&self, name: &str) -> Option<&TopicType> {
        self.topics.iter().find(|t| t.info.name == name)
    }

    /// A port whose declared sample type is not registered, as the fix names it.
    pub fn unregistered(&self) -> Option<String> {
        for (k, _) in &self.kinds {
            for p in k.inputs.iter().chain(&k.outputs) {
                let Some(m) = p.msg else { continue };
                if self.topic(m.name).is_none() {
                    return Some(format!(
                        "loop kind {:?}, port {:?}: its sample type {:?} is not registered; \
                         add `.with_topic::<ItsType>()` to the registry",
                        k.name, p.port, m.name
                    ));
                }
            }
        }
        None
    }

    /// Makes this the registry of the process. Once, before anything reads it: a second
    /// install (or one after the default was taken) would silently lose kinds, so it
    /// panics instead, and so does a port whose sample type is not registered (no tool
    /// could open its topic).
    pub fn install(self) {
        if let Some(e) = self.unregistered() {
            panic!("{e}");
        }
        let tools = self.tools.clone();
        assert!(
            INSTALLED.set(self).is_ok(),
            "the registry is installed once, before anything reads it"
        );
        crate::config::tool::install(&tools);
    }
}

static INSTALLED: OnceLock<Registry> = OnceLock::new();

/// The registry of this process, installing `default()` if none is yet.
pub fn installed_or(default: fn() -> Registry) -> &'static Registry {
    let r = INSTALLED.get_or_init(default);
    crate::config::tool::install(r.tool_tables());
    r
}

/// The installed registry. A binary installs one at start-up (`flightloop::cli::main`
/// does); reading it before is a programming error, and panics saying so.
pub fn installed() -> &'static Registry {
    INSTALLED.get().expect(
        "no registry installed: a binary installs one at start-up (flightloop::cli::main does)",
    )
}

/// The port declarations of every installed kind (what config validation needs).
pub fn infos() -> Vec<KindInfo> {
    installed().kinds.iter().map(|(k, _)| k.clone()).collect()
}

/// The installed kind named `name`.
pub fn find(name: &str) -> Option<(KindInfo, Builder)> {
    installed()
        .kinds
        .iter()
        .find(|(k, _)| k.name == name)
        .cloned()
}

/// The loop set of the run in directory `run`, as it runs: its config.toml validated
/// against the installed kinds.
pub fn run_config(run: &std::path::Path) -> Result<crate::config::Resolved, ConfigError> {
    let cfg = run.join(crate::run_dir::CONFIG);
    let name = cfg.display().to_string();
    let text = std::fs::read_to_string(&cfg).map_err(|e| ConfigError {
        source_name: Some(name.clone()),
        problems: vec![format!(
            "cannot read it ({e}): is {} a run directory?",
            run.display()
        )],
    })?;
    let set = crate::config::parse(&text, Some(&name))?;
    crate::config::validate(set, &infos(), crate::rt::cpu_count(), None)
}

/// Tool entry `E` of the installed sample type named `name`: None when this executable
/// does not know the type (or built it without the tool).
pub fn entry<E: Any>(name: &str) -> Option<&'static E> {
    installed().topic(name)?.entry::<E>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Control, Synthetic};

    struct A(u32);
    struct B;

    #[test]
    fn a_type_carries_the_entries_it_was_given_and_no_other() {
        let t = TopicType::of::<Control>().with_entry(A(7));
        assert_eq!(t.info.name, "Control");
        assert_eq!(t.size, std::mem::size_of::<Control>());
        assert_eq!(t.entry::<A>().map(|a| a.0), Some(7));
        assert!(t.entry::<B>().is_none());
    }

    #[test]
    #[should_panic(expected = "sample type \"Control\" is registered twice")]
    fn a_sample_type_cannot_be_registered_twice() {
        let _ = Registry::new()
            .with_topic_type(TopicType::of::<Control>())
            .with_topic_type(TopicType::of::<Control>());
    }

    #[test]
    fn a_port_of_an_unregistered_type_is_named_with_the_fix() {
        let r = Registry::new().with(crate::synthetic::kinds());
        let e = r.unregistered().expect("Synthetic is not registered");
        assert!(
            e.contains("\"Synthetic\" is not registered") && e.contains(".with_topic::<"),
            "{e}"
        );
        let r = r.with_topic_type(TopicType::of::<Synthetic>());
        assert_eq!(r.unregistered(), None);
    }
}
