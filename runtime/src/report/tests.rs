use super::faults::{transport_verdict, TransportOutcome};
use super::*;

#[test]
fn a_fault_outcome_is_rendered_and_read_by_its_keys_alone() {
    let m = |name: &str, key: &str, value: Option<f64>, unit: &str, decimals| {
        Measure::new(name, key, value, unit, decimals, "not within the run")
    };
    let o = FaultOutcome {
        measures: vec![
            m("error", "err_m", Some(0.123), "m", 2),
            m("recovery", "rec_s", None, "s", 2),
            m("count", "n", Some(3.0), "", 0),
        ],
    };
    assert_eq!(
        o.render(),
        "error 0.12 m, recovery not within the run, count 3"
    );
    assert_eq!(o.get("err_m"), Some(0.123));
    assert_eq!(o.get("rec_s"), None);
    assert_eq!(o.get("nope"), None);
}

fn verdict(kind: &str, depth: usize, fired: &[&str], superseded: u64) -> String {
    transport_verdict(&TransportOutcome {
        kind: kind.parse().unwrap(),
        injected: 10,
        depth,
        first_detector: "gap",
        fired,
        gaps: 40,
        superseded,
    })
}

#[test]
fn a_drop_is_harmless_only_on_a_latest_value_topic_where_nothing_was_lost() {
    // No lost sample (the gap detector did not fire) and samples superseded between
    // reads: the drops fell where a newer sample would have replaced them anyway.
    assert!(verdict("drop", 1, &[], 30).starts_with("not seen as lost"));
    assert!(verdict("burst", 1, &[], 30).contains("30 superseded"));
    // A lost sample is a detection, whatever else happened.
    assert_eq!(
        verdict("drop", 1, &["gap"], 30),
        "detected by the gap check"
    );
    // On a queue every missing sample is lost; nothing seen there is a miss. So is a
    // latest-value topic where nothing was superseded either (no reader slower).
    assert_eq!(verdict("drop", 4, &[], 30), "NOT detected");
    assert_eq!(verdict("drop", 1, &[], 0), "NOT detected");
    // The other latest-value cases keep their own verdicts.
    assert!(verdict("duplicate", 1, &[], 0).starts_with("invisible"));
    assert!(verdict("reorder", 1, &[], 0).contains("40 on the busiest reader"));
    assert_eq!(
        verdict("duplicate", 1, &["duplicate", "gap"], 0),
        "detected by the duplicate and gap checks"
    );
    let mut o = TransportOutcome {
        kind: crate::fault::FaultKind::Drop,
        injected: 0,
        depth: 1,
        first_detector: "gap",
        fired: &[],
        gaps: 0,
        superseded: 0,
    };
    assert!(transport_verdict(&o).starts_with("not injected"));
    o.injected = 3;
    o.first_detector = "stale";
    assert!(transport_verdict(&o).starts_with("not detected: the delay"));
}

#[test]
fn a_tools_summary_without_its_tool_is_shown_as_written() {
    // No registry is installed in this test binary: no tool renders `mavlink`.
    let r = Report {
        tools: [(
            "mavlink".to_string(),
            serde_json::json!({"problems": ["the MAVLink bridge failed before it was ready"]}),
        )]
        .into(),
        ..Default::default()
    };
    let md = super::render_markdown(&r);
    assert!(
        md.contains("## mavlink\n\nThis executable has no tool that reads it; as written:"),
        "{md}"
    );
    assert!(
        md.contains("the MAVLink bridge failed before it was ready"),
        "{md}"
    );
    // And the report's JSON keeps the tool's key where it was.
    let j: serde_json::Value = serde_json::to_value(&r).unwrap();
    assert_eq!(
        j["mavlink"]["problems"][0],
        "the MAVLink bridge failed before it was ready"
    );
    let back: Report = serde_json::from_value(j).unwrap();
    assert_eq!(back, r);
}
