//! `flightloop inject`: a fault into a run in progress, live. The options name an armed
//! fault of the run's config (`--fault NAME`, or `--topic` and `--kind` matching exactly one
//! armed fault and no other fault option), or describe a topic fault as a `[[fault]]` table
//! would; the runtime's injection engine (`flightloop_runtime::inject`) checks and sends it.

use anyhow::Result;
use std::path::PathBuf;

use clap::builder::PossibleValuesParser;
use flightloop_runtime::fault::{FaultConfig, FaultKind, JITTERS};
use flightloop_runtime::inject::Request;

/// What `flightloop inject` takes.
#[derive(clap::Args, Debug, Default)]
pub struct InjectArgs {
    /// The run directory (runs/<id>) of a run in progress.
    #[arg(long)]
    pub run: PathBuf,
    /// An armed fault of the run's config, by name.
    #[arg(long)]
    pub fault: Option<String>,
    /// The topic of a fault described here.
    #[arg(long)]
    pub topic: Option<String>,
    /// Its kind: drop, burst, delay, duplicate, reorder, freeze, corrupt, nan, inf, set,
    /// add, ramp, noise, scale.
    #[arg(long, value_parser = clap::builder::TypedValueParser::map(
            PossibleValuesParser::new(FaultKind::topic_names()),|k| k.parse::<FaultKind>().expect("a possible value is a kind")
        ))]
    pub kind: Option<FaultKind>,
    /// "publish" (default: every reader) or "receive" (the readers' side).
    #[arg(long, value_parser = PossibleValuesParser::new(crate::args::SIDES))]
    pub side: Option<String>,
    /// Receive side: the one loop whose input is faulted (default: every reader).
    #[arg(long)]
    pub reader: Option<String>,
    /// Float field (nan, inf, set, add, ramp, noise, scale): name or name[i].
    #[arg(long)]
    pub field: Option<String>,
    #[arg(long, allow_hyphen_values = true)]
    pub value: Option<f64>,
    /// Per sample (default 1).
    #[arg(long)]
    pub probability: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// corrupt: bits flipped per sample.
    #[arg(long)]
    pub bits: Option<u32>,
    /// delay [ms] and its uniform jitter [ms].
    #[arg(long = "delay-ms")]
    pub delay_ms: Option<f64>,
    #[arg(long = "jitter-ms")]
    pub jitter_ms: Option<f64>,
    /// delay: the jitter's distribution: uniform (default), normal, exponential.
    #[arg(long, value_parser = PossibleValuesParser::new(JITTERS))]
    pub jitter: Option<String>,
    /// delay: release in due order (jitter reorders).
    #[arg(long)]
    pub reorder: bool,
    /// burst: Gilbert-Elliott good -> bad and bad -> good probabilities, loss in each.
    #[arg(long)]
    pub p: Option<f64>,
    #[arg(long)]
    pub r: Option<f64>,
    #[arg(long = "loss-bad")]
    pub loss_bad: Option<f64>,
    #[arg(long = "loss-good")]
    pub loss_good: Option<f64>,
    /// How long: seconds, or with a unit (2s, 500ms).
    #[arg(long = "for", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub for_s: f64,
}

impl InjectArgs {
    /// The request these options make.
    pub fn request(&self) -> Request {
        Request {
            run: self.run.clone(),
            fault: self.fault.clone(),
            kind: self.kind,
            spec: FaultConfig {
                topic: self.topic.clone(),
                side: self.side.clone(),
                reader: self.reader.clone(),
                field: self.field.clone(),
                value: self.value,
                probability: self.probability,
                seed: self.seed,
                bits: self.bits,
                delay_ms: self.delay_ms,
                jitter_ms: self.jitter_ms,
                jitter: self.jitter.clone(),
                reorder: self.reorder,
                p: self.p,
                r: self.r,
                loss_bad: self.loss_bad,
                loss_good: self.loss_good,
                ..Default::default()
            },
            for_s: self.for_s,
        }
    }
}

/// `flightloop inject`.
pub fn inject(a: &InjectArgs) -> Result<()> {
    println!("{}", flightloop_runtime::inject::inject(&a.request())?);
    Ok(())
}
