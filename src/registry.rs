//! The binary's registry: the built-in loop kinds and sample types, and a user's own next to
//! them. The registry itself is the runtime's (`flightloop_runtime::registry`), which every
//! loop process and tool reads; this module composes it, because only the binary knows
//! which tools it was built with: a sample type registered here carries the entry of each
//! enabled tool (echo/hz and the probe always; the recorder and replay with `mcap`; the
//! Zenoh bridge with `zenoh`), made for that type.
//!
//! A binary installs its registry once, at start-up ([`crate::cli::main`] does): the
//! built-in kinds, and a user's own next to them (`Registry::builtin().with(my_kinds())`),
//! with the sample types their ports carry (a user's own with `.with_topic::<MyType>()`).
//! Every command reads the installed one, and so does every loop process, which is the same
//! executable started again: a user's binary runs its own kinds in its own processes.

use flightloop_runtime::config::KindInfo;
use flightloop_runtime::msg::Message;
use flightloop_runtime::node::Builder;
use flightloop_runtime::registry::{self as rt_registry, TopicType};
use flightloop_runtime::report::Outcomes;

/// A set of loop kinds, each with its declaration (ports, parameters) and builder, and the
/// sample types their topics carry.
#[derive(Clone)]
pub struct Registry(rt_registry::Registry);

impl Registry {
    /// The kinds that come with flightloop (synthetic, plant, the quadrotor and fixed-wing
    /// stacks) and the sample types their ports carry.
    pub fn builtin() -> Self {
        use flightloop_runtime::msg::{ParamState, Synthetic};
        use flightloop_stack::msg::*;
        let r = rt_registry::Registry::new()
            .with(flightloop_runtime::synthetic::kinds())
            .with(flightloop_stack::plant::kinds())
            .with(flightloop_stack::kinds())
            .with_outcomes(Some(flightloop_stack::outcome::fault_outcomes));
        // The tools that own a table of a loop set, as this executable was built.
        #[cfg(feature = "mavlink")]
        let r = r.with_tool_table(flightloop_mavlink::config::table());
        #[cfg(feature = "zenoh")]
        let r = r.with_tool_table(flightloop_zenoh::config::table());
        #[cfg(feature = "foxglove")]
        let r = r.with_tool_table(flightloop_foxglove::config::table());
        Self(r)
            .with_topic::<VehicleState>()
            .with_topic::<Sensors>()
            .with_topic::<ActuatorCommand>()
            .with_topic::<AttitudeSetpoint>()
            .with_topic::<VelocitySetpoint>()
            .with_topic::<PathSetpoint>()
            .with_topic::<Synthetic>()
            .with_topic::<ParamState>()
    }

    /// Replaces the hook that measures each fault's outcome in a run's report (the built-in
    /// one: the flight stack's path error, altitude, tilt and recovery); None leaves the
    /// transport's view alone.
    pub fn with_outcomes(self, outcomes: Option<Outcomes>) -> Self {
        Self(self.0.with_outcomes(outcomes))
    }

    /// The hook that measures each fault's outcome.
    pub fn outcomes(&self) -> Option<Outcomes> {
        self.0.outcomes()
    }

    /// Adds `kinds` after those already here. A kind whose name is taken would be
    /// ambiguous in a loop set: that is a programming error, and panics naming it.
    pub fn with(self, kinds: impl IntoIterator<Item = (KindInfo, Builder)>) -> Self {
        Self(self.0.with(kinds))
    }

    /// Adds the sample type `T`, which echo, hz, the recorder, replay, the probe and the
    /// Zenoh bridge then understand on any topic that carries it. A type whose name is
    /// taken would be ambiguous on the bus: a programming error, and panics naming it.
    pub fn with_topic<T: Message>(self) -> Self {
        Self(self.0.with_topic_type(topic_type::<T>()))
    }

    /// Adds the tool that owns loop sets' table `t.key` (see `flightloop_runtime::tool`).
    pub fn with_tool_table(self, t: flightloop_runtime::tool::ToolTable) -> Self {
        Self(self.0.with_tool_table(t))
    }

    /// Every kind, in registration order.
    pub fn kinds(&self) -> &[(KindInfo, Builder)] {
        self.0.kinds()
    }

    /// Every sample type, in registration order.
    pub fn topics(&self) -> &[TopicType] {
        self.0.topics()
    }

    /// A port whose declared sample type is not registered, as the fix names it.
    pub fn unregistered(&self) -> Option<String> {
        self.0.unregistered()
    }

    /// Makes this the registry of the process. Once, before any command reads it: a second
    /// install (or one after the built-in kinds were read) would silently lose kinds, so it
    /// panics instead, and so does a port whose sample type is not registered (no tool
    /// could open its topic).
    pub fn install(self) {
        self.0.install()
    }
}

/// The entry of `T` with every enabled tool's code for it.
pub fn topic_type<T: Message>() -> TopicType {
    let t = TopicType::of::<T>()
        .with_entry(crate::watch::Entry::of::<T>())
        .with_entry(crate::probe::Entry::of::<T>());
    #[cfg(feature = "mcap")]
    let t = t
        .with_entry(crate::recorder::Entry::of::<T>())
        .with_entry(crate::replay::Entry::of::<T>());
    #[cfg(feature = "zenoh")]
    let t = t.with_entry(crate::zenohbridge::Entry::of::<T>());
    #[cfg(feature = "foxglove")]
    let t = t.with_entry(crate::foxglove::serve::Entry::of::<T>());
    t
}

/// The registry of this process: the installed one, else the built-in kinds and types.
pub fn installed() -> &'static rt_registry::Registry {
    rt_registry::installed_or(|| Registry::builtin().0)
}

/// All registered loop kinds.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    installed().kinds().to_vec()
}

/// The port declarations of every kind (what config validation needs).
pub fn infos() -> Vec<KindInfo> {
    installed();
    rt_registry::infos()
}

/// The kind named `name`.
pub fn find(name: &str) -> Option<(KindInfo, Builder)> {
    installed();
    rt_registry::find(name)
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
    fn every_built_in_port_carries_a_registered_type_with_each_tool_s_entry() {
        let r = Registry::builtin();
        assert_eq!(r.unregistered(), None);
        for t in r.topics() {
            assert!(t.entry::<crate::watch::Entry>().is_some(), "{t:?}");
            assert!(t.entry::<crate::probe::Entry>().is_some(), "{t:?}");
            #[cfg(feature = "mcap")]
            assert!(t.entry::<crate::recorder::Entry>().is_some(), "{t:?}");
        }
    }

    #[test]
    #[should_panic(expected = "sample type \"VehicleState\" is registered twice")]
    fn a_sample_type_cannot_be_registered_twice() {
        let _ = Registry::builtin().with_topic::<flightloop_stack::msg::VehicleState>();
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
