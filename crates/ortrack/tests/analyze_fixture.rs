//! `ortrack analyze` parity with the reference toolkits on the metrics fixture
//! (fixtures README section 10): every overall and per-sequence figure and
//! every curve point of `expected_ortrack.json`, `expected_pytracking.json` and
//! `expected_got10k.json`.
//!
//! Tolerance: 1e-4 percentage points (the bound). The float32 figures
//! are computed in the reference's order; the reported count of bit-exact
//! values says how close the order is, the bound is what the test enforces.

use std::path::PathBuf;

use ortrack::eval::analysis::{analyze, Analysis, TrackerResults};
use ortrack::eval::datasets::read_anno_dir;
use ortrack::eval::metrics::{Protocol, Scores};
use serde_json::Value;

/// Bound on every figure, in percentage points (the acceptance bound).
const TOL_PCT: f64 = 1e-4;

fn metrics_dir() -> PathBuf {
    ortrack_testing::fixtures().join("metrics")
}

fn run(protocol: Protocol) -> Analysis {
    let m = metrics_dir();
    let seqs = read_anno_dir(&m.join("uav_tiny/anno/UAV123")).unwrap();
    let trackers: Vec<TrackerResults> = ["trackerA", "trackerB"]
        .iter()
        .map(|t| TrackerResults::parse(m.join("uav_tiny/results").join(t).to_str().unwrap()))
        .collect();
    analyze(&seqs, &trackers, protocol, false).unwrap()
}

fn expected(name: &str) -> Value {
    let p: PathBuf = metrics_dir().join(name);
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

#[derive(Default)]
struct Checker {
    n: usize,
    exact: usize,
    worst: f64,
    failures: Vec<String>,
}

impl Checker {
    fn check(&mut self, what: &str, got: f64, want: f64) {
        self.n += 1;
        let d = (got - want).abs();
        if got == want {
            self.exact += 1;
        }
        self.worst = self.worst.max(d);
        // Negated so that a NaN difference fails too.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(d <= TOL_PCT) {
            self.failures
                .push(format!("{what}: got {got}, expected {want} (diff {d:e})"));
        }
    }
    fn curve(&mut self, what: &str, got: &[f64], want: &Value, scale: f64) {
        let want = want.as_array().unwrap_or_else(|| panic!("{what} missing"));
        assert_eq!(got.len(), want.len(), "{what} length");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            self.check(&format!("{what}[{i}]"), *g, w.as_f64().unwrap() * scale);
        }
    }
    fn finish(self, name: &str) {
        eprintln!(
            "{name}: {} values, {} bit-exact, worst |diff| {:e} pp",
            self.n, self.exact, self.worst
        );
        assert!(
            self.failures.is_empty(),
            "{name}:\n{}",
            self.failures.join("\n")
        );
    }
}

fn f(v: &Value, k: &str) -> f64 {
    let x = &v[k];
    x.as_f64()
        .or_else(|| x[0].as_f64())
        .unwrap_or_else(|| panic!("key {k} missing in {v}"))
}

fn overall_of(a: &Analysis) -> Vec<Scores> {
    a.scores_over(&a.subset(None))
        .into_iter()
        .map(|t| t.overall)
        .collect()
}

#[test]
fn pytracking_uav_protocol_matches_reference() {
    let a = run(Protocol::PytrackingUav);
    let e = expected("expected_pytracking.json");
    let mut c = Checker::default();
    for (ti, s) in overall_of(&a).iter().enumerate() {
        let t = &a.trackers[ti].name;
        let o = &e["overall"][t];
        c.check(&format!("{t} AUC"), s.auc, f(o, "AUC"));
        c.check(&format!("{t} P@20"), s.precision, f(o, "Precision@20"));
        c.check(
            &format!("{t} NP"),
            s.norm_precision.unwrap(),
            f(o, "NormPrecision@0.20"),
        );
        c.check(&format!("{t} OP50"), s.op50, f(o, "OP50"));
        c.check(&format!("{t} OP75"), s.op75, f(o, "OP75"));
        c.curve(
            &format!("{t} succ"),
            &s.success_curve,
            &o["success_curve_percent"],
            1.0,
        );
        c.curve(
            &format!("{t} prec"),
            &s.precision_curve,
            &o["precision_curve_percent"],
            1.0,
        );
        c.curve(
            &format!("{t} norm"),
            s.norm_precision_curve.as_ref().unwrap(),
            &o["norm_precision_curve_percent"],
            1.0,
        );
        for (si, seq) in a.sequences.iter().enumerate() {
            let s = a.sequence_scores(ti, si);
            let p = &e["per_sequence"][t][seq];
            c.check(&format!("{t}/{seq} AUC"), s.auc, f(p, "AUC"));
            c.check(
                &format!("{t}/{seq} P@20"),
                s.precision,
                f(p, "Precision@20"),
            );
            c.check(
                &format!("{t}/{seq} NP"),
                s.norm_precision.unwrap(),
                f(p, "NormPrecision@0.20"),
            );
            c.curve(
                &format!("{t}/{seq} succ"),
                &s.success_curve,
                &p["success_curve_fraction"],
                100.0,
            );
            c.curve(
                &format!("{t}/{seq} prec"),
                &s.precision_curve,
                &p["precision_curve_fraction"],
                100.0,
            );
            c.curve(
                &format!("{t}/{seq} norm"),
                s.norm_precision_curve.as_ref().unwrap(),
                &p["norm_precision_curve_fraction"],
                100.0,
            );
        }
    }
    c.finish("pytracking-uav");
}

#[test]
fn ortrack_protocol_matches_reference() {
    let a = run(Protocol::Ortrack);
    let e = expected("expected_ortrack.json");
    let mut c = Checker::default();
    for (ti, s) in overall_of(&a).iter().enumerate() {
        let t = &a.trackers[ti].name;
        let te = &e["trackers"][t];
        let o = &te["overall"];
        c.check(&format!("{t} AUC"), s.auc, f(o, "AUC"));
        c.check(&format!("{t} P@20"), s.precision, f(o, "Precision@20"));
        c.check(
            &format!("{t} NP"),
            s.norm_precision.unwrap(),
            f(o, "NormPrecision@0.20"),
        );
        c.check(&format!("{t} OP50"), s.op50, f(o, "OP50"));
        c.check(&format!("{t} OP75"), s.op75, f(o, "OP75"));
        c.curve(
            &format!("{t} succ"),
            &s.success_curve,
            &te["success_curve"],
            100.0,
        );
        c.curve(
            &format!("{t} prec"),
            &s.precision_curve,
            &te["precision_curve"],
            100.0,
        );
        c.curve(
            &format!("{t} norm"),
            s.norm_precision_curve.as_ref().unwrap(),
            &te["norm_precision_curve"],
            100.0,
        );
        for (si, seq) in a.sequences.iter().enumerate() {
            let s = a.sequence_scores(ti, si);
            let p = &te["per_sequence"][seq];
            c.check(&format!("{t}/{seq} AUC"), s.auc, f(p, "AUC"));
            c.check(
                &format!("{t}/{seq} P@20"),
                s.precision,
                f(p, "Precision@20"),
            );
            c.check(
                &format!("{t}/{seq} NP"),
                s.norm_precision.unwrap(),
                f(p, "NormPrecision@0.20"),
            );
        }
    }
    c.finish("ortrack");
}

#[test]
fn got10k_protocol_matches_reference() {
    let a = run(Protocol::Got10k);
    let e = expected("expected_got10k.json");
    let mut c = Checker::default();
    for (ti, s) in overall_of(&a).iter().enumerate() {
        let t = &a.trackers[ti].name;
        let o = &e[t]["overall"];
        c.check(
            &format!("{t} success"),
            s.auc,
            100.0 * f(o, "success_score"),
        );
        c.check(
            &format!("{t} precision"),
            s.precision,
            100.0 * f(o, "precision_score"),
        );
        c.check(
            &format!("{t} success rate"),
            s.op50,
            100.0 * f(o, "success_rate"),
        );
        c.check(&format!("{t} fps"), s.fps.unwrap(), f(o, "speed_fps"));
        c.curve(
            &format!("{t} succ"),
            &s.success_curve,
            &o["success_curve"],
            100.0,
        );
        c.curve(
            &format!("{t} prec"),
            &s.precision_curve,
            &o["precision_curve"],
            100.0,
        );
        assert!(s.norm_precision.is_none());
        for (si, seq) in a.sequences.iter().enumerate() {
            let s = a.sequence_scores(ti, si);
            let p = &e[t]["seq_wise"][seq];
            c.check(
                &format!("{t}/{seq} success"),
                s.auc,
                100.0 * f(p, "success_score"),
            );
            c.check(
                &format!("{t}/{seq} precision"),
                s.precision,
                100.0 * f(p, "precision_score"),
            );
            c.check(
                &format!("{t}/{seq} success rate"),
                s.op50,
                100.0 * f(p, "success_rate"),
            );
            c.check(&format!("{t}/{seq} fps"), s.fps.unwrap(), f(p, "speed_fps"));
            c.curve(
                &format!("{t}/{seq} succ"),
                &s.success_curve,
                &p["success_curve"],
                100.0,
            );
            c.curve(
                &format!("{t}/{seq} prec"),
                &s.precision_curve,
                &p["precision_curve"],
                100.0,
            );
        }
    }
    c.finish("got10k");
}

#[test]
fn thresholds_are_the_reference_ones() {
    let e = expected("expected_pytracking.json");
    let t = &e["thresholds"];
    let eq = |got: &[f64], want: &Value| {
        let w: Vec<f64> = want
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(got, w.as_slice());
    };
    eq(
        &ortrack::eval::metrics::PYTRACKING_OVERLAP_THRESHOLDS,
        &t["overlap"],
    );
    eq(
        &ortrack::eval::metrics::center_thresholds(),
        &t["center_px"],
    );
    eq(
        &ortrack::eval::metrics::norm_center_thresholds(),
        &t["center_norm"],
    );
}
