//! The loop-kind registry: every kind a loop set may name, with its ports and builder.
//! Kinds come from the crates that define them; adding one never touches the runtime.
//!
//! A binary installs its registry once, at start-up ([`crate::cli::main`] does): the
//! built-in kinds, and a user's own next to them (`Registry::builtin().with(my_kinds())`),
//! with the sample types their ports carry ([`crate::topics`]; a user's own with
//! `.with_topic::<MyType>()`).
//! Every command reads the installed one, and so does every loop process, which is the same
//! executable started again: a user's binary runs its own kinds in its own processes.

use flightloop_runtime::config::KindInfo;
use flightloop_runtime::msg::Message;
use flightloop_runtime::node::Builder;
use flightloop_runtime::report::Outcomes;
use std::sync::OnceLock;

use crate::topics::TopicType;

/// A set of loop kinds, each with its declaration (ports, parameters) and builder.
#[derive(Clone)]
pub struct Registry {
    kinds: Vec<(KindInfo, Builder)>,
    topics: Vec<TopicType>,
    outcomes: Option<Outcomes>,
}

impl Registry {
    /// The kinds that come with flightloop: synthetic, plant, the quadrotor and fixed-wing
    /// stacks, the recorder and the probe.
    pub fn builtin() -> Self {
        let mut k = flightloop_runtime::synthetic::kinds();
        k.extend(flightloop_plant::node::kinds());
        k.extend(flightloop_stack::kinds());
        Self {
            kinds: k,
            topics: crate::topics::builtin(),
            outcomes: Some(flightloop_stack::outcome::fault_outcomes),
        }
    }

    /// Replaces the hook that measures each fault's outcome in a run's report (the built-in
    /// one: the flight stack's path error, altitude, tilt and recovery); None leaves the
    /// transport's view alone.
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

    /// Adds the sample type `T`, which echo, hz, top, the recorder, replay, the probe and
    /// the bridges then understand on any topic that carries it. A type whose name is taken
    /// would be ambiguous on the bus: a programming error, and panics naming it.
    pub fn with_topic<T: Message>(mut self) -> Self {
        assert!(
            !self.topics.iter().any(|t| t.info.name == T::NAME),
            "sample type {:?} is registered twice; give the new one another name",
            T::NAME
        );
        self.topics.push(TopicType::of::<T>());
        self
    }

    /// Every kind, in registration order.
    pub fn kinds(&self) -> &[(KindInfo, Builder)] {
        &self.kinds
    }

    /// Every sample type, in registration order.
    pub fn topics(&self) -> &[TopicType] {
        &self.topics
    }

    /// A port whose declared sample type is not registered, as the fix names it.
    pub fn unregistered(&self) -> Option<String> {
        for (k, _) in &self.kinds {
            for p in k.inputs.iter().chain(&k.outputs) {
                let Some(m) = p.msg else { continue };
                if !self.topics.iter().any(|t| t.info.name == m.name) {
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

    /// Makes this the registry of the process. Once, before any command reads it: a second
    /// install (or one after the built-in kinds were read) would silently lose kinds, so it
    /// panics instead, and so does a port whose sample type is not registered (no tool
    /// could open its topic).
    pub fn install(self) {
        if let Some(e) = self.unregistered() {
            panic!("{e}");
        }
        assert!(
            INSTALLED.set(self).is_ok(),
            "the loop-kind registry is installed once, before any command reads it"
        );
    }
}

static INSTALLED: OnceLock<Registry> = OnceLock::new();

/// The registry of this process: the installed one, else the built-in kinds.
pub fn installed() -> &'static Registry {
    INSTALLED.get_or_init(Registry::builtin)
}

/// All registered loop kinds.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    installed().kinds.clone()
}

/// The port declarations of every kind (what config validation needs).
pub fn infos() -> Vec<KindInfo> {
    installed().kinds.iter().map(|(k, _)| k.clone()).collect()
}

/// The kind named `name`.
pub fn find(name: &str) -> Option<(KindInfo, Builder)> {
    installed()
        .kinds
        .iter()
        .find(|(k, _)| k.name == name)
        .cloned()
}

/// The loop-kind reference in Markdown: ports and the parameter table of every kind, as
/// `docs/kinds.md` holds it (a test keeps the file equal to this).
pub fn markdown() -> String {
    use std::fmt::Write as _;
    let mut s = String::from(
        "# Loop kinds\n\nGenerated by `flightloop kinds --markdown` from the kinds' own tables; \
         `check` validates every `[loop.params]` against them. A parameter marked (live) can \
         change while its loop runs (`flightloop param set`, `[[param]]`).\n",
    );
    for (k, _) in installed().kinds() {
        let _ = write!(s, "\n## `{}`\n\n{}.\n\n", k.name, k.description);
        for p in &k.inputs {
            let _ = writeln!(
                s,
                "- input `{}` (default topic `{}`, depth {}{})",
                p.port,
                p.default_topic,
                p.depth,
                if p.optional { ", optional" } else { "" }
            );
        }
        for p in &k.outputs {
            let _ = writeln!(
                s,
                "- output `{}` (default topic `{}`{})",
                p.port,
                p.default_topic,
                if p.command { ", command" } else { "" }
            );
        }
        s.push('\n');
        s.push_str(&flightloop_runtime::param::markdown_table(k.params));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_declared_default_is_inside_its_own_declaration() {
        for (k, _) in kinds() {
            for p in k.params {
                if let Some(v) = p.default_value() {
                    assert!(
                        p.check(&v).is_ok(),
                        "{}.{}: default {} fails its own check: {:?}",
                        k.name,
                        p.name,
                        p.default,
                        p.check(&v)
                    );
                } else {
                    assert!(
                        p.default.is_empty(),
                        "{}.{}: default {:?} is not TOML",
                        k.name,
                        p.name,
                        p.default
                    );
                }
            }
            let mut names: Vec<&str> = k.params.iter().map(|p| p.name).collect();
            names.sort();
            names.dedup();
            assert_eq!(
                names.len(),
                k.params.len(),
                "{}: a parameter declared twice",
                k.name
            );
        }
    }

    #[test]
    #[should_panic(expected = "loop kind \"plant\" is registered twice")]
    fn a_kind_name_cannot_be_registered_twice() {
        let plant = Registry::builtin()
            .kinds()
            .iter()
            .find(|(k, _)| k.name == "plant")
            .cloned()
            .unwrap();
        let _ = Registry::builtin().with([plant]);
    }

    #[test]
    fn every_built_in_port_carries_a_registered_type() {
        assert_eq!(Registry::builtin().unregistered(), None);
    }

    #[test]
    #[should_panic(expected = "sample type \"VehicleState\" is registered twice")]
    fn a_sample_type_cannot_be_registered_twice() {
        let _ = Registry::builtin().with_topic::<flightloop_runtime::msg::VehicleState>();
    }

    #[test]
    fn a_port_of_an_unregistered_type_is_named_with_the_fix() {
        let mut r = Registry::builtin();
        r.topics
            .retain(|t| t.info.name != flightloop_runtime::msg::Sensors::NAME);
        let e = r.unregistered().expect("Sensors is not registered");
        assert!(
            e.contains("port \"sensors\"") && e.contains(".with_topic::<"),
            "{e}"
        );
    }

    #[test]
    fn live_parameters_are_reals_and_fit_the_param_state() {
        for (k, _) in installed().kinds() {
            let live: Vec<_> = k.params.iter().filter(|p| p.live).collect();
            assert!(
                live.len() <= flightloop_runtime::msg::MAX_LIVE_PARAMS,
                "{}: more live parameters than ParamState holds",
                k.name
            );
            for p in live {
                assert!(
                    p.live_range().is_some(),
                    "{}.{}: a live parameter must be a real",
                    k.name,
                    p.name
                );
            }
        }
    }

    #[test]
    fn docs_kinds_md_is_the_generated_reference() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/kinds.md");
        let committed = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            committed == markdown(),
            "docs/kinds.md is out of date: run `cargo run -- kinds --markdown > docs/kinds.md`"
        );
    }
}
