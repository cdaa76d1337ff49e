use super::*;
use crate::msg::checksum_of;

#[test]
fn the_wire_values_of_jitters_do_not_move() {
    // Live requests carry these indices between processes of possibly different
    // builds: reordering them is a protocol change (the kinds' are pinned in `kind`).
    assert_eq!(JITTERS, ["uniform", "normal", "exponential"]);
}
use crate::msg::Synthetic;

fn fault(kind: &str) -> FaultConfig {
    FaultConfig {
        kind: kind.parse().unwrap(),
        topic: Some("t".into()),
        ..Default::default()
    }
}

/// Runs `n` samples (seq 1..=n at 1 ms) through `faults`; returns what was sent.
fn run(faults: &[FaultConfig], n: u64) -> (Vec<Synthetic>, Vec<FaultRecord>) {
    let mut tf = TopicFaults::<Synthetic>::new("t", faults, Side::Publish, 0, 0, 1000.0, 10.0)
        .unwrap()
        .unwrap();
    let mut sent = vec![];
    for k in 1..=n {
        let mut s = Synthetic::default();
        s.header.seq = k;
        s.header.stamp_ns = k * 1_000_000;
        s.values[0] = k as f64;
        s.header.checksum = checksum_of(&s);
        tf.process(s, k * 1_000_000, &mut |x| {
            sent.push(x);
            Ok(())
        })
        .unwrap();
    }
    (sent, tf.records())
}

#[test]
fn drop_with_probability_is_reproducible_and_ledgered() {
    let mut f = fault("drop");
    f.probability = Some(0.3);
    f.seed = 7;
    let (a, ra) = run(std::slice::from_ref(&f), 1000);
    let (b, _) = run(&[f], 1000);
    assert_eq!(a, b, "same seed, same samples");
    assert_eq!(a.len() as u64 + ra[0].injected, 1000);
    // About 30 % (binomial sd 14.5 of 1000: within 5 sd).
    assert!(
        (ra[0].injected as i64 - 300).abs() < 73,
        "{}",
        ra[0].injected
    );
    // The ledger's seqs are exactly the missing ones.
    let missing: Vec<u64> = (1..=1000)
        .filter(|k| !a.iter().any(|s| s.header.seq == *k))
        .collect();
    assert_eq!(&missing[..LEDGER_SEQS], &ra[0].seqs[..]);
}

#[test]
fn the_sample_after_a_swallowed_run_announces_it_with_a_good_checksum() {
    let mut f = fault("drop");
    f.start_s = 0.0101;
    f.duration_s = Some(0.003);
    let (sent, r) = run(&[f], 20);
    // 11, 12, 13 dropped: 14 says 3 were swallowed before it; no other sample says any.
    assert_eq!(r[0].injected, 3);
    for s in &sent {
        let want = if s.header.seq == 14 { 3 } else { 0 };
        assert_eq!(
            crate::msg::swallowed_before(&s.header),
            want,
            "{}",
            s.header.seq
        );
        assert_eq!(s.header.checksum, checksum_of(s), "{}", s.header.seq);
    }
}

#[test]
fn an_announcement_on_a_corrupted_sample_leaves_its_checksum_broken() {
    let mut drop = fault("drop");
    drop.start_s = 0.0101;
    drop.duration_s = Some(0.003);
    let mut corrupt = fault("corrupt");
    corrupt.start_s = 0.0135;
    corrupt.duration_s = Some(0.001);
    let (sent, _) = run(&[drop, corrupt], 20);
    // 14 carries the announcement of 11..13 and a flipped bit: still refused by a reader.
    let s14 = sent.iter().find(|s| s.header.seq == 14).unwrap();
    assert_ne!(s14.header.checksum, checksum_of(s14));
    assert!(sent
        .iter()
        .filter(|s| s.header.seq != 14)
        .all(|s| s.header.checksum == checksum_of(s)));
}

#[test]
fn the_window_bounds_the_fault() {
    let mut f = fault("drop");
    f.start_s = 0.1;
    f.duration_s = Some(0.05);
    let (sent, r) = run(&[f], 300);
    // Samples at 100 .. 149 ms are dropped: 50.
    assert_eq!(r[0].injected, 50);
    assert_eq!(r[0].first_ns, 100_000_000);
    assert_eq!(sent.len(), 250);
}

#[test]
fn corrupt_breaks_the_checksum_and_nan_keeps_it() {
    let (sent, _) = run(&[fault("corrupt")], 50);
    assert!(sent.iter().all(|s| s.header.checksum != checksum_of(s)));
    let mut f = fault("nan");
    f.field = Some("values[3]".into());
    let (sent, _) = run(&[f], 50);
    assert!(sent
        .iter()
        .all(|s| s.header.checksum == checksum_of(s) && s.values[3].is_nan()));
}

#[test]
fn delay_holds_in_order_and_reorder_swaps_pairs() {
    let mut f = fault("delay");
    f.delay_ms = Some(5.0);
    f.start_s = 0.0;
    f.duration_s = Some(0.0105);
    let (sent, r) = run(&[f], 40);
    assert_eq!(r[0].injected, 10);
    let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
    // 1..=10 are held 5 ms: 1 leaves when sample 6 is published, after it.
    let mut sorted = seqs.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (1..=40).collect::<Vec<_>>());
    assert!(seqs.windows(2).filter(|w| w[1] < w[0]).count() > 0);
    let (sent, r) = run(&[fault("reorder")], 10);
    let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
    assert_eq!(seqs, vec![2, 1, 4, 3, 6, 5, 8, 7, 10, 9]);
    assert_eq!(r[0].injected, 5);
    assert_eq!(
        r[0].seqs,
        vec![1, 3, 5, 7, 9],
        "the sample that arrives late"
    );
}

#[test]
fn freeze_replays_the_last_good_payload_with_fresh_headers() {
    let mut f = fault("freeze");
    f.start_s = 0.0105;
    let (sent, r) = run(&[f], 20);
    assert_eq!(r[0].injected, 10);
    for s in &sent[10..] {
        assert_eq!(s.values[0], 10.0, "sample 10's payload");
        assert_eq!(s.header.checksum, checksum_of(s));
    }
    assert_eq!(sent[19].header.seq, 20);
}

#[test]
fn burst_loss_comes_in_runs() {
    let mut f = fault("burst");
    f.p = Some(0.02);
    f.r = Some(0.2);
    f.seed = 3;
    let (sent, r) = run(&[f], 20_000);
    // Stationary bad-state share p / (p + r) = 1 / 11: about 1818 of 20 000 lost.
    let lost = r[0].injected as f64;
    assert!((lost - 20_000.0 / 11.0).abs() < 400.0, "{lost}");
    // Mean run length of losses 1 / r = 5.
    let mut runs = 0;
    let mut prev = 0;
    for s in &sent {
        if s.header.seq > prev + 1 {
            runs += 1;
        }
        prev = s.header.seq;
    }
    let mean_run = lost / runs as f64;
    assert!((mean_run - 5.0).abs() < 1.0, "{mean_run}");
}

#[test]
fn bad_tables_are_refused_with_the_field() {
    let f = fault("delay");
    assert!(f.problems("fault[0]")[0].contains("fault[0].delay_ms"));
    let e = toml::from_str::<FaultConfig>("kind = \"explode\"\ntopic = \"t\"")
        .err()
        .unwrap();
    assert!(e.to_string().contains("not a fault kind"), "{e}");
    let mut f = fault("nan");
    f.field = Some("speed".into());
    let e = TopicFaults::<Synthetic>::new("t", &[f], Side::Publish, 0, 0, 1000.0, 1.0)
        .err()
        .unwrap();
    assert!(e.contains("values[0..13]"), "{e}");
    let f = FaultConfig {
        kind: FaultKind::Kill,
        ..Default::default()
    };
    assert!(f.problems("fault[1]")[0].contains("fault[1].target"));
}

#[test]
fn gilbert_elliott_probabilities_are_checked_for_every_kind() {
    // A burst fault needs p and r in 0..1, and its losses in 0..1.
    let mut b = fault("burst");
    b.p = None;
    b.r = Some(0.5);
    b.loss_bad = Some(1.5);
    let pb = b.problems("fault[0]");
    assert!(
        pb.iter()
            .any(|m| m.contains("fault[0].p: a burst fault needs p")),
        "{pb:?}"
    );
    assert!(pb
        .iter()
        .any(|m| m.contains("fault[0].loss_bad: 1.5 is a loss probability")));
    assert!(!pb.iter().any(|m| m.contains("fault[0].r")), "{pb:?}");
    // Another kind ignores them, but a value that is no probability is refused (a NaN
    // did not survive a live request's round trip: a fuzz finding).
    let mut d = fault("delay");
    d.delay_ms = Some(2.0);
    assert!(
        d.problems("fault[1]").is_empty(),
        "{:?}",
        d.problems("fault[1]")
    );
    d.loss_bad = Some(f64::NAN);
    let pd = d.problems("fault[1]");
    assert!(
        pd.iter()
            .any(|m| m.contains("fault[1].loss_bad: NaN is a probability")),
        "{pd:?}"
    );
}

#[test]
fn live_slots_install_renew_and_refuse() {
    let mut tf = TopicFaults::<Synthetic>::new("t", &[], Side::Publish, 2, 0, 1000.0, 1.0)
        .unwrap()
        .unwrap();
    let nan = FaultParams {
        kind: FaultKind::Nan,
        field: 3,
        probability: 1.0,
        ..Default::default()
    };
    assert!(tf.idle(0), "free slots never act");
    // A field the sample does not have, a probability outside 0..1: refused.
    assert!(!tf.install(5, &FaultParams { field: 13, ..nan }, 0, 10));
    assert!(!tf.install(
        5,
        &FaultParams {
            probability: 1.5,
            ..nan
        },
        0,
        10
    ));
    assert!(tf.install(5, &nan, 2_000_000, 4_000_000));
    // The same request again renews the window, it takes no second slot.
    assert!(tf.install(5, &nan, 2_000_000, 5_000_000));
    let drop = FaultParams {
        kind: FaultKind::Drop,
        probability: 1.0,
        ..Default::default()
    };
    assert!(tf.install(6, &drop, 7_000_000, 8_000_000));
    assert!(!tf.install(7, &drop, 0, 1), "both slots are taken");
    let mut sent = vec![];
    for k in 1..=10u64 {
        let mut s = Synthetic::default();
        s.header.seq = k;
        s.header.checksum = checksum_of(&s);
        tf.process(s, k * 1_000_000, &mut |x| {
            sent.push(x);
            Ok(())
        })
        .unwrap();
    }
    // NaN on samples at 2, 3, 4 ms; sample 7 dropped.
    let nans: Vec<u64> = sent
        .iter()
        .filter(|s| s.values[3].is_nan())
        .map(|s| s.header.seq)
        .collect();
    assert_eq!(nans, vec![2, 3, 4]);
    assert_eq!(sent.len(), 9);
    let r = tf.records();
    assert_eq!(r.len(), 2);
    assert_eq!(
        (r[0].name.as_str(), r[0].kind.name(), r[0].injected),
        ("live-5", "nan", 3)
    );
    assert_eq!((r[1].name.as_str(), r[1].seqs.clone()), ("live-6", vec![7]));
    assert_eq!(
        r[0].events,
        vec![(2_000_000, 2), (3_000_000, 3), (4_000_000, 4)]
    );
}

#[test]
fn a_closing_reorder_window_sends_the_waiting_sample_in_order() {
    let mut f = fault("reorder");
    f.duration_s = Some(0.0025);
    let (sent, r) = run(&[f], 6);
    let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
    // 1 and 2 swapped; 3 waits for its pair, the window closes: 3 then 4, in order.
    assert_eq!(seqs, vec![2, 1, 3, 4, 5, 6]);
    assert_eq!(r[0].injected, 1);
}

#[test]
fn sides_and_readers_select_the_port() {
    let mut f = fault("drop");
    f.side = Some("receive".into());
    f.reader = Some("a".into());
    assert!(f.acts_at("t", Side::Receive("a")));
    assert!(!f.acts_at("t", Side::Receive("b")));
    assert!(!f.acts_at("t", Side::Publish));
    f.reader = None;
    assert!(f.acts_at("t", Side::Receive("b")), "every reader");
    f.side = Some("sideways".into());
    assert!(f.problems("fault[0]")[0].contains("fault[0].side"));
    let mut g = fault("drop");
    g.reader = Some("a".into());
    assert!(g.problems("fault[2]")[0].contains("fault[2].reader: only a receive-side"));
    g.reader = None;
    g.name = Some("live-3".into());
    assert!(g.problems("fault[2]")[0].contains("reserved"));
}

#[test]
fn delay_jitter_follows_its_distribution() {
    // 20 000 samples 100 us apart, each held 5 ms plus its jitter (scale 2 ms), released
    // in due order at the first publish after it is due: the mean hold is 5 ms plus the
    // jitter's mean (uniform 1 ms, half-normal 2 sqrt(2 / pi) = 1.596 ms, exponential
    // 2 ms; the cap at 10 x the scale removes e^-10 of it) plus half a step (0.05 ms) of
    // release granularity. Standard error of the mean under 0.015 ms: within 0.1 ms.
    for (dist, mean_jitter_ms) in [
        ("uniform", 1.0),
        ("normal", 2.0 * (2.0 / core::f64::consts::PI).sqrt()),
        ("exponential", 2.0),
    ] {
        let mut f = fault("delay");
        f.delay_ms = Some(5.0);
        f.jitter_ms = Some(2.0);
        f.jitter = Some(dist.into());
        f.reorder = true;
        f.seed = 9;
        let mut tf = TopicFaults::<Synthetic>::new("t", &[f], Side::Publish, 0, 0, 1e4, 3.0)
            .unwrap()
            .unwrap();
        let step = 100_000u64;
        let mut held_ms = vec![];
        for k in 1..=20_000u64 {
            let mut s = Synthetic::default();
            s.header.seq = k;
            s.header.stamp_ns = k * step;
            s.header.checksum = checksum_of(&s);
            tf.process(s, k * step, &mut |x| {
                held_ms.push((k * step - x.header.stamp_ns) as f64 * 1e-6);
                Ok(())
            })
            .unwrap();
        }
        let mean = held_ms.iter().sum::<f64>() / held_ms.len() as f64;
        let want = 5.0 + mean_jitter_ms + 0.05;
        assert!(held_ms.len() > 19_000, "{dist}: {}", held_ms.len());
        assert!(
            (mean - want).abs() < 0.1,
            "{dist}: mean hold {mean} ms, want {want}"
        );
        assert!(
            held_ms.iter().all(|h| *h <= 5.0 + 20.0 + 0.1),
            "{dist}: capped"
        );
    }
    let mut f = fault("delay");
    f.delay_ms = Some(1.0);
    f.jitter = Some("pareto".into());
    assert!(f.problems("fault[0]")[0].contains("fault[0].jitter: \"pareto\""));
}
