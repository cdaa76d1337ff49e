//! The sample-type registry: every type a topic may carry, known by name at run time.
//!
//! A topic's type is a name in a run's config (`Message::NAME`, from the kind that declares
//! the port); echo, hz and top, the recorder, replay, the probe and the Zenoh bridge open
//! the topic as that type. What each of them does with a type is generic over it
//! ([`ForType`]), so each registered type carries the monomorphised entry of every such tool,
//! made when it is registered ([`TopicType::of`]), the way a loop kind carries its builder.
//! A user's crate adds its own types next to the built-in ones
//! (`Registry::builtin().with(my_kinds()).with_topic::<MyType>()`), and every tool then
//! understands them; nothing matches on a closed list.
//!
//! The tools keep their typed iceoryx2 endpoints (`Receiver<T>`, `Publisher<T>`): the
//! service's type check (name, size, alignment) stays iceoryx2's own, and no byte-level
//! endpoint has to imitate it.

use anyhow::Result;
use flightloop_runtime::bus::BusError;
use flightloop_runtime::msg::{Message, MsgInfo};

/// Something done with the sample type of a topic, known by name only at run time.
pub trait ForType {
    type Out;
    fn call<T: Message>(self) -> Self::Out;
}

/// One sample type: its declaration and what each tool does with it.
#[derive(Clone, Copy)]
pub struct TopicType {
    /// Name (`Message::NAME`), float fields and limits.
    pub info: MsgInfo,
    /// Size of a sample [bytes], header included.
    pub size: usize,
    pub(crate) watch: fn(crate::watch::Watch<'_>) -> Result<()>,
    pub(crate) probe: fn(crate::probe::TryPublish<'_>) -> Result<(), BusError>,
    #[cfg(feature = "mcap")]
    pub(crate) record: fn(crate::recorder::Open<'_>) -> Result<Box<dyn crate::recorder::Recorded>>,
    #[cfg(feature = "mcap")]
    pub(crate) feed: fn(crate::replay::MakeFeed<'_>) -> Result<Box<dyn crate::replay::Feed>>,
    #[cfg(feature = "mcap")]
    pub(crate) collect:
        fn(crate::replay::MakeCollect<'_>) -> Result<Box<dyn crate::replay::Collect>>,
    #[cfg(feature = "zenoh")]
    pub(crate) export:
        fn(crate::zenohbridge::OpenExport<'_>) -> Result<Box<dyn crate::zenohbridge::Export>>,
    #[cfg(feature = "zenoh")]
    pub(crate) import:
        fn(crate::zenohbridge::OpenImport<'_>) -> Result<Box<dyn crate::zenohbridge::Import>>,
}

impl std::fmt::Debug for TopicType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicType")
            .field("name", &self.info.name)
            .field("size", &self.size)
            .finish_non_exhaustive()
    }
}

impl TopicType {
    /// The entry of `T`, every tool's code for it made here.
    pub fn of<T: Message>() -> Self {
        Self {
            info: MsgInfo::of::<T>(),
            size: std::mem::size_of::<T>(),
            watch: watch_as::<T>,
            probe: probe_as::<T>,
            #[cfg(feature = "mcap")]
            record: record_as::<T>,
            #[cfg(feature = "mcap")]
            feed: feed_as::<T>,
            #[cfg(feature = "mcap")]
            collect: collect_as::<T>,
            #[cfg(feature = "zenoh")]
            export: export_as::<T>,
            #[cfg(feature = "zenoh")]
            import: import_as::<T>,
        }
    }
}

// One function per tool, generic over the type only, so that each is a `fn` for every
// lifetime of its argument (a generic visitor parameter would fix the lifetime).
fn watch_as<T: Message>(v: crate::watch::Watch<'_>) -> Result<()> {
    v.call::<T>()
}
fn probe_as<T: Message>(v: crate::probe::TryPublish<'_>) -> Result<(), BusError> {
    v.call::<T>()
}
#[cfg(feature = "mcap")]
fn record_as<T: Message>(
    v: crate::recorder::Open<'_>,
) -> Result<Box<dyn crate::recorder::Recorded>> {
    v.call::<T>()
}
#[cfg(feature = "mcap")]
fn feed_as<T: Message>(v: crate::replay::MakeFeed<'_>) -> Result<Box<dyn crate::replay::Feed>> {
    v.call::<T>()
}
#[cfg(feature = "mcap")]
fn collect_as<T: Message>(
    v: crate::replay::MakeCollect<'_>,
) -> Result<Box<dyn crate::replay::Collect>> {
    v.call::<T>()
}
#[cfg(feature = "zenoh")]
fn export_as<T: Message>(
    v: crate::zenohbridge::OpenExport<'_>,
) -> Result<Box<dyn crate::zenohbridge::Export>> {
    v.call::<T>()
}
#[cfg(feature = "zenoh")]
fn import_as<T: Message>(
    v: crate::zenohbridge::OpenImport<'_>,
) -> Result<Box<dyn crate::zenohbridge::Import>> {
    v.call::<T>()
}

/// The registered type named `name` (a `Message::NAME`); None for one this executable does
/// not know.
pub fn find(name: &str) -> Option<TopicType> {
    crate::registry::installed()
        .topics()
        .iter()
        .find(|t| t.info.name == name)
        .copied()
}

/// The sample types that come with flightloop: the flight samples, the synthetic load and
/// the live-parameter state. (Loop statistics are the recorder's own, not a topic's.)
pub fn builtin() -> Vec<TopicType> {
    use flightloop_runtime::msg::*;
    vec![
        TopicType::of::<VehicleState>(),
        TopicType::of::<Sensors>(),
        TopicType::of::<ActuatorCommand>(),
        TopicType::of::<AttitudeSetpoint>(),
        TopicType::of::<VelocitySetpoint>(),
        TopicType::of::<PathSetpoint>(),
        TopicType::of::<Synthetic>(),
        TopicType::of::<ParamState>(),
    ]
}
