//! Result tables: the terminal table of `ortrack analyze`, and the CSV,
//! markdown and LaTeX files of `--out`, shaped like the paper's tables
//! (one row per tracker, Prec. and Succ. in percent with one decimal, best
//! value in bold, trackers ranked by Succ.).

use super::analysis::{Analysis, TrackerScores};
use super::metrics::Scores;

/// Trackers of `scores` in ranking order: by Succ. (AUC), then Prec., descending.
pub fn ranked(scores: &[TrackerScores]) -> Vec<&TrackerScores> {
    let mut v: Vec<&TrackerScores> = scores.iter().collect();
    v.sort_by(|a, b| {
        b.overall
            .auc
            .total_cmp(&a.overall.auc)
            .then(b.overall.precision.total_cmp(&a.overall.precision))
    });
    v
}

/// A table column: its heading and the getter of its value.
type Column = (&'static str, fn(&Scores) -> Option<f64>);

/// Column headings and getters of the tables, in the paper's order.
fn columns() -> [Column; 6] {
    [
        ("Prec.", |s| Some(s.precision)),
        ("Succ.", |s| Some(s.auc)),
        ("NormPrec.", |s| s.norm_precision),
        ("OP50", |s| Some(s.op50)),
        ("OP75", |s| Some(s.op75)),
        ("FPS", |s| s.fps),
    ]
}

fn cell(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into())
}

/// The best value of each column (for bold marking).
fn best(rows: &[&TrackerScores]) -> Vec<Option<f64>> {
    columns()
        .iter()
        .map(|(_, get)| rows.iter().filter_map(|r| get(&r.overall)).reduce(f64::max))
        .collect()
}

fn is_best(v: Option<f64>, best: Option<f64>) -> bool {
    // Compare at the printed precision, so ties in the table are all bold.
    matches!((v, best), (Some(v), Some(b)) if format!("{v:.1}") == format!("{b:.1}"))
}

/// A plain-text table for the terminal: one row per tracker, ranked.
pub fn terminal_table(title: &str, scores: &[TrackerScores]) -> String {
    let rows = ranked(scores);
    let name_w = rows.iter().map(|r| r.name.len()).max().unwrap_or(7).max(7);
    let mut s = format!("{title}\n{:<name_w$}", "Tracker");
    for (h, _) in columns() {
        s.push_str(&format!("  {h:>9}"));
    }
    s.push('\n');
    s.push_str(&"-".repeat(name_w + 11 * columns().len()));
    s.push('\n');
    for r in rows {
        s.push_str(&format!("{:<name_w$}", r.name));
        for (_, get) in columns() {
            s.push_str(&format!("  {:>9}", cell(get(&r.overall))));
        }
        s.push('\n');
    }
    s
}

/// The per-sequence terminal table of one tracker.
pub fn sequence_table(analysis: &Analysis, tracker: usize) -> String {
    let name_w = analysis
        .sequences
        .iter()
        .map(|s| s.len())
        .max()
        .unwrap_or(8)
        .max(8);
    let mut s = format!(
        "{}: per sequence\n{:<name_w$}",
        analysis.trackers[tracker].name, "Sequence"
    );
    for (h, _) in columns() {
        s.push_str(&format!("  {h:>9}"));
    }
    s.push('\n');
    for (i, seq) in analysis.sequences.iter().enumerate() {
        let sc = analysis.sequence_scores(tracker, i);
        s.push_str(&format!("{seq:<name_w$}"));
        for (_, get) in columns() {
            s.push_str(&format!("  {:>9}", cell(get(&sc))));
        }
        s.push('\n');
    }
    s
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// CSV of every figure at full precision: one row per tracker and sequence
/// plus one `overall` row per tracker (and per attribute subset, if any).
pub fn csv(analysis: &Analysis, attributes: &[String]) -> String {
    let mut s =
        String::from("tracker,subset,sequence,auc,precision,norm_precision,op50,op75,fps\n");
    let num = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
    let mut row = |t: &str, subset: &str, seq: &str, sc: &Scores| {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            csv_field(t),
            csv_field(subset),
            csv_field(seq),
            sc.auc,
            sc.precision,
            num(sc.norm_precision),
            sc.op50,
            sc.op75,
            num(sc.fps)
        ));
    };
    for ts in analysis.scores_over(&analysis.subset(None)) {
        row(&ts.name, "all", "overall", &ts.overall);
    }
    for a in attributes {
        let idx = analysis.subset(Some(a));
        if idx.is_empty() {
            continue;
        }
        for ts in analysis.scores_over(&idx) {
            row(&ts.name, a, "overall", &ts.overall);
        }
    }
    for (ti, t) in analysis.trackers.iter().enumerate() {
        for (si, seq) in analysis.sequences.iter().enumerate() {
            row(&t.name, "all", seq, &analysis.sequence_scores(ti, si));
        }
    }
    s
}

/// A markdown table (GitHub flavour), best values in bold.
pub fn markdown(caption: &str, scores: &[TrackerScores]) -> String {
    let rows = ranked(scores);
    let best = best(&rows);
    let mut s = format!("{caption}\n\n| Tracker |");
    for (h, _) in columns() {
        s.push_str(&format!(" {h} |"));
    }
    s.push_str("\n| --- |");
    for _ in columns() {
        s.push_str(" ---: |");
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!("| {} |", r.name.replace('|', "\\|")));
        for (i, (_, get)) in columns().iter().enumerate() {
            let v = get(&r.overall);
            if is_best(v, best[i]) {
                s.push_str(&format!(" **{}** |", cell(v)));
            } else {
                s.push_str(&format!(" {} |", cell(v)));
            }
        }
        s.push('\n');
    }
    s
}

fn latex_escape(s: &str) -> String {
    let mut o = String::new();
    for c in s.chars() {
        match c {
            '_' | '%' | '&' | '#' | '$' | '{' | '}' => {
                o.push('\\');
                o.push(c);
            }
            '\\' => o.push_str("\\textbackslash{}"),
            '~' => o.push_str("\\textasciitilde{}"),
            '^' => o.push_str("\\textasciicircum{}"),
            _ => o.push(c),
        }
    }
    o
}

/// A LaTeX `table` with a booktabs `tabular`, best values in `\textbf`.
pub fn latex(caption: &str, scores: &[TrackerScores]) -> String {
    let rows = ranked(scores);
    let best = best(&rows);
    let mut s = String::from("\\begin{table}[t]\n\\centering\n");
    s.push_str(&format!("\\caption{{{}}}\n", latex_escape(caption)));
    s.push_str(&format!(
        "\\begin{{tabular}}{{l{}}}\n\\toprule\n",
        "c".repeat(columns().len())
    ));
    s.push_str("Tracker");
    for (h, _) in columns() {
        s.push_str(&format!(" & {h}"));
    }
    s.push_str(" \\\\\n\\midrule\n");
    for r in rows {
        s.push_str(&latex_escape(&r.name));
        for (i, (_, get)) in columns().iter().enumerate() {
            let v = get(&r.overall);
            if is_best(v, best[i]) {
                s.push_str(&format!(" & \\textbf{{{}}}", cell(v)));
            } else {
                s.push_str(&format!(" & {}", cell(v)));
            }
        }
        s.push_str(" \\\\\n");
    }
    s.push_str("\\bottomrule\n\\end{tabular}\n\\end{table}\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ts(name: &str, auc: f64, prec: f64) -> TrackerScores {
        TrackerScores {
            name: name.into(),
            overall: Scores {
                auc,
                precision: prec,
                norm_precision: None,
                op50: 50.0,
                op75: 25.0,
                fps: Some(100.0),
                success_curve: vec![],
                precision_curve: vec![],
                norm_precision_curve: None,
            },
        }
    }

    #[test]
    fn tables_rank_by_success_and_mark_best() {
        let s = [ts("low", 40.0, 90.0), ts("ORTrack_D", 65.04, 85.6)];
        let md = markdown("UAV123", &s);
        let lines: Vec<&str> = md.lines().collect();
        assert!(
            lines[4].starts_with("| ORTrack_D | 85.6 | **65.0** | - |"),
            "{md}"
        );
        assert!(lines[5].contains("**90.0**"), "{md}");
        let tex = latex("UAV123 (ortrack)", &s);
        assert!(
            tex.contains("ORTrack\\_D & 85.6 & \\textbf{65.0} & -"),
            "{tex}"
        );
        let term = terminal_table("t", &s);
        assert!(term.find("ORTrack_D").unwrap() < term.find("low").unwrap());
    }
}
