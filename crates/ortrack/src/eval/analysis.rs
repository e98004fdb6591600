//! Scoring trackers' raw results against a benchmark's ground truth: the
//! per-sequence curves, the overall scores, attribute subsets, and the JSON
//! document of `ortrack analyze --json`.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::datasets::Sequence;
use super::metrics::{
    frame_errors, scores, sequence_curves, sequence_fps, MetricsError, Protocol, Scores,
    SequenceCurves,
};
use super::results::{find_time_file, read_boxes, read_times, BoxFileError};

/// One tracker's results folder (pytracking layout: `<seq>.txt` per sequence,
/// optional `<seq>_time.txt` or `times/<seq>_time.txt`).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerResults {
    /// Display name (defaults to the folder's name).
    pub name: String,
    /// The results folder.
    pub dir: PathBuf,
}

impl TrackerResults {
    /// Parses `DIR` or `DIR=NAME` (the CLI's `--results` syntax).
    pub fn parse(spec: &str) -> TrackerResults {
        match spec.rsplit_once('=') {
            Some((d, n)) if !n.is_empty() && !d.is_empty() => TrackerResults {
                name: n.to_string(),
                dir: PathBuf::from(d),
            },
            _ => TrackerResults::from_dir(PathBuf::from(spec)),
        }
    }

    /// The results in folder `dir`, named after the folder (its whole path
    /// where it has no final name), never split at a `=`.
    pub fn from_dir(dir: PathBuf) -> TrackerResults {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        TrackerResults { name, dir }
    }

    /// The result file of sequence `seq`: `<seq>.txt`, accepting the other
    /// spelling of UAV123 names (`uav_bike1` vs `bike1`) as ORTrack writes them.
    pub fn result_file(&self, seq: &str) -> Option<PathBuf> {
        let mut names = vec![seq.to_string()];
        match seq.strip_prefix("uav_") {
            Some(bare) => names.push(bare.to_string()),
            None => names.push(format!("uav_{seq}")),
        }
        names
            .into_iter()
            .map(|n| self.dir.join(format!("{n}.txt")))
            .find(|p| p.is_file())
    }

    fn time_file(&self, seq: &str) -> Option<PathBuf> {
        find_time_file(&self.dir, seq)
            .or_else(|| {
                seq.strip_prefix("uav_")
                    .and_then(|b| find_time_file(&self.dir, b))
            })
            .or_else(|| find_time_file(&self.dir, &format!("uav_{seq}")))
    }
}

/// Failure of an analysis.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// A result or time file could not be read.
    #[error(transparent)]
    File(#[from] BoxFileError),
    /// A tracker's results folder does not exist, or is not a folder.
    #[error("tracker '{tracker}': the results folder {dir} {why}")]
    ResultsFolder {
        /// Tracker name.
        tracker: String,
        /// The path given.
        dir: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// A tracker has no result for a sequence.
    #[error("tracker '{tracker}': no result file for sequence '{sequence}' in {dir}")]
    MissingResult {
        /// Tracker name.
        tracker: String,
        /// Sequence name.
        sequence: String,
        /// Results folder.
        dir: PathBuf,
    },
    /// A sequence could not be scored.
    #[error("{path}: {source}")]
    Metrics {
        /// The result file.
        path: PathBuf,
        /// What went wrong.
        source: MetricsError,
    },
    /// A sequence's ground truth has no valid box (every frame NaN, zero-size
    /// or marked invisible): every score would be an artefact of the protocol.
    #[error("{}: sequence '{sequence}' has no valid ground-truth box (every frame is NaN, zero-size or marked absent); nothing to score it on", path.as_ref().map_or_else(|| "ground truth".into(), |p| p.display().to_string()))]
    NoValidGroundTruth {
        /// The sequence.
        sequence: String,
        /// Its ground-truth file, when known.
        path: Option<PathBuf>,
    },
    /// Two trackers have the same name.
    #[error("two result folders are both named '{0}': name them with DIR=NAME")]
    DuplicateName(String),
    /// Nothing to analyse.
    #[error("{0}")]
    Empty(String),
}

/// One tracker's scored sequences.
#[derive(Debug, Clone)]
pub struct TrackerAnalysis {
    /// Tracker name.
    pub name: String,
    /// Curves per sequence, in the benchmark's sequence order.
    pub curves: Vec<SequenceCurves>,
    /// Speed per sequence (from the time files), when known.
    pub fps: Vec<Option<f64>>,
}

/// The scored results of several trackers on one set of sequences.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The protocol used.
    pub protocol: Protocol,
    /// Sequence names in order.
    pub sequences: Vec<String>,
    /// Attributes per sequence.
    pub attributes: Vec<Vec<String>>,
    /// Per tracker, in the order given.
    pub trackers: Vec<TrackerAnalysis>,
}

/// Scores every tracker on every sequence under `protocol`.
///
/// A missing result file is an error unless `skip_missing`, in which case the
/// sequence is dropped for *all* trackers (as pytracking's `skip_missing_seq`
/// does), so every tracker is scored on the same set.
pub fn analyze(
    sequences: &[Sequence],
    trackers: &[TrackerResults],
    protocol: Protocol,
    skip_missing: bool,
) -> Result<Analysis, AnalysisError> {
    if trackers.is_empty() {
        return Err(AnalysisError::Empty(
            "no results given (--results DIR)".into(),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for t in trackers {
        if !seen.insert(t.name.as_str()) {
            return Err(AnalysisError::DuplicateName(t.name.clone()));
        }
    }
    for t in trackers {
        // A folder that is not there holds no result for any sequence: say so,
        // not that the first sequence's file is missing.
        let why = match std::fs::metadata(&t.dir) {
            Ok(m) if m.is_dir() => continue,
            Ok(_) => "is a file; expected a folder of <seq>.txt result files".to_string(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                "does not exist (expected a folder of <seq>.txt result files)".to_string()
            }
            Err(e) => format!("cannot be read: {e}"),
        };
        return Err(AnalysisError::ResultsFolder {
            tracker: t.name.clone(),
            dir: t.dir.clone(),
            why,
        });
    }
    let mut kept = Vec::new();
    for s in sequences {
        let mut all = true;
        for t in trackers {
            if t.result_file(&s.name).is_none() {
                if !skip_missing {
                    return Err(AnalysisError::MissingResult {
                        tracker: t.name.clone(),
                        sequence: s.name.clone(),
                        dir: t.dir.clone(),
                    });
                }
                tracing::warn!(tracker = %t.name, sequence = %s.name, "no result file; sequence skipped");
                all = false;
            }
        }
        if all {
            kept.push(s);
        }
    }
    if kept.is_empty() {
        return Err(AnalysisError::Empty(
            "no sequence has results from every tracker".into(),
        ));
    }
    let gts: Vec<_> = kept.iter().map(|s| masked_ground_truth(s)).collect();
    for (s, gt) in kept.iter().zip(&gts) {
        if !gt.iter().any(super::metrics::is_valid_gt) {
            return Err(AnalysisError::NoValidGroundTruth {
                sequence: s.name.clone(),
                path: s.annotation.clone(),
            });
        }
    }
    let mut out = Vec::new();
    for t in trackers {
        let mut curves = Vec::with_capacity(kept.len());
        let mut fps = Vec::with_capacity(kept.len());
        for (s, gt) in kept.iter().zip(&gts) {
            let path = t.result_file(&s.name).expect("checked above");
            let pred = read_boxes(&path)?;
            let errors =
                frame_errors(gt, &pred, protocol).map_err(|source| AnalysisError::Metrics {
                    path: path.clone(),
                    source,
                })?;
            curves.push(sequence_curves(&errors, protocol));
            fps.push(match t.time_file(&s.name) {
                Some(p) => sequence_fps(&read_times(&p, pred.len())?),
                None => None,
            });
        }
        out.push(TrackerAnalysis {
            name: t.name.clone(),
            curves,
            fps,
        });
    }
    Ok(Analysis {
        protocol,
        sequences: kept.iter().map(|s| s.name.clone()).collect(),
        attributes: kept.iter().map(|s| s.attributes.clone()).collect(),
        trackers: out,
    })
}

/// The GT with frames where the benchmark says the target is not visible
/// marked absent (NaN), so every protocol treats them as invalid frames.
fn masked_ground_truth(s: &Sequence) -> Vec<super::metrics::BBox> {
    match &s.target_visible {
        None => s.ground_truth.clone(),
        Some(vis) => s
            .ground_truth
            .iter()
            .enumerate()
            .map(|(i, b)| {
                if vis.get(i).copied().unwrap_or(true) {
                    *b
                } else {
                    [f64::NAN; 4]
                }
            })
            .collect(),
    }
}

/// Scores of one tracker on a subset of sequences.
#[derive(Debug, Clone, Serialize)]
pub struct TrackerScores {
    /// Tracker name.
    pub name: String,
    /// Scores over the subset.
    pub overall: Scores,
}

impl Analysis {
    /// Indices of the sequences carrying `attribute` (all sequences for `None`).
    pub fn subset(&self, attribute: Option<&str>) -> Vec<usize> {
        (0..self.sequences.len())
            .filter(|&i| attribute.is_none_or(|a| self.attributes[i].iter().any(|x| x == a)))
            .collect()
    }

    /// Every attribute some sequence carries, in first-seen order.
    pub fn attribute_names(&self) -> Vec<String> {
        let mut names: Vec<String> = Vec::new();
        for a in self.attributes.iter().flatten() {
            if !names.contains(a) {
                names.push(a.clone());
            }
        }
        names
    }

    /// Overall scores of each tracker over the sequences `idx`.
    pub fn scores_over(&self, idx: &[usize]) -> Vec<TrackerScores> {
        self.trackers
            .iter()
            .map(|t| {
                let c: Vec<&SequenceCurves> = idx.iter().map(|&i| &t.curves[i]).collect();
                let f: Vec<Option<f64>> = idx.iter().map(|&i| t.fps[i]).collect();
                TrackerScores {
                    name: t.name.clone(),
                    overall: scores(&c, &f, self.protocol),
                }
            })
            .collect()
    }

    /// Scores of one tracker on one sequence.
    pub fn sequence_scores(&self, tracker: usize, seq: usize) -> Scores {
        let t = &self.trackers[tracker];
        scores(&[&t.curves[seq]], &[t.fps[seq]], self.protocol)
    }

    /// The `--json` document: `{"protocol", "trackers": {NAME: {"overall",
    /// "per_sequence": {SEQ: ...}}}}`, plus `"attributes"` when requested.
    pub fn to_json(&self, attributes: &[String]) -> serde_json::Value {
        use serde_json::{json, Map, Value};
        let all: Vec<usize> = self.subset(None);
        let overall = self.scores_over(&all);
        let mut trackers = Map::new();
        for (ti, ts) in overall.into_iter().enumerate() {
            let mut per = Map::new();
            for (si, name) in self.sequences.iter().enumerate() {
                per.insert(
                    name.clone(),
                    serde_json::to_value(self.sequence_scores(ti, si)).unwrap_or(Value::Null),
                );
            }
            trackers.insert(
                ts.name.clone(),
                json!({"overall": ts.overall, "per_sequence": Value::Object(per)}),
            );
        }
        let mut doc = Map::new();
        doc.insert("protocol".into(), json!(self.protocol.name()));
        doc.insert("sequences".into(), json!(self.sequences));
        doc.insert("trackers".into(), Value::Object(trackers));
        if !attributes.is_empty() {
            let mut attrs = Map::new();
            for a in attributes {
                let idx = self.subset(Some(a));
                let mut m = Map::new();
                m.insert("num_sequences".into(), json!(idx.len()));
                if !idx.is_empty() {
                    let mut t = Map::new();
                    for ts in self.scores_over(&idx) {
                        t.insert(
                            ts.name,
                            serde_json::to_value(ts.overall).unwrap_or(Value::Null),
                        );
                    }
                    m.insert("trackers".into(), Value::Object(t));
                }
                attrs.insert(a.clone(), Value::Object(m));
            }
            doc.insert("attributes".into(), Value::Object(attrs));
        }
        Value::Object(doc)
    }
}

/// The default display name of a results folder.
pub fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_spec_parsing() {
        let t = TrackerResults::parse("/a/b/trackerA");
        assert_eq!(
            (t.name.as_str(), t.dir.as_path()),
            ("trackerA", Path::new("/a/b/trackerA"))
        );
        let t = TrackerResults::parse("/a/b/x=ORTrack-DeiT");
        assert_eq!(
            (t.name.as_str(), t.dir.as_path()),
            ("ORTrack-DeiT", Path::new("/a/b/x"))
        );
        // A folder given as such is never split at its `=`.
        let t = TrackerResults::from_dir(PathBuf::from("/a/b/run=1"));
        assert_eq!(
            (t.name.as_str(), t.dir.as_path()),
            ("run=1", Path::new("/a/b/run=1"))
        );
    }

    #[test]
    fn uav_prefix_is_optional_in_result_names() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("uav_bike1.txt"), "1,2,3,4\n").unwrap();
        std::fs::write(d.path().join("car1.txt"), "1,2,3,4\n").unwrap();
        let t = TrackerResults {
            name: "t".into(),
            dir: d.path().to_path_buf(),
        };
        assert!(t.result_file("bike1").is_some());
        assert!(t.result_file("uav_car1").is_some());
        assert!(t.result_file("car2").is_none());
    }

    #[test]
    fn missing_results_error_or_skip_for_all_trackers() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a");
        let b = d.path().join("b");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        for dir in [&a, &b] {
            std::fs::write(dir.join("s1.txt"), "0,0,10,10\n1,1,10,10\n").unwrap();
        }
        std::fs::write(a.join("s2.txt"), "0,0,10,10\n").unwrap();
        let seq = |n: &str| Sequence {
            name: n.into(),
            frames: vec![],
            ground_truth: vec![[0.0, 0.0, 10.0, 10.0]; 2],
            attributes: vec![],
            target_visible: None,
            annotation: None,
        };
        let seqs = [seq("s1"), seq("s2")];
        let ts = [
            TrackerResults::parse(a.to_str().unwrap()),
            TrackerResults::parse(b.to_str().unwrap()),
        ];
        let e = analyze(&seqs, &ts, Protocol::Ortrack, false).unwrap_err();
        assert!(e.to_string().contains("'s2'"), "{e}");
        let an = analyze(&seqs, &ts, Protocol::Ortrack, true).unwrap();
        assert_eq!(an.sequences, vec!["s1".to_string()]);
        let same = [ts[0].clone(), ts[0].clone()];
        assert!(matches!(
            analyze(&seqs, &same, Protocol::Ortrack, true),
            Err(AnalysisError::DuplicateName(_))
        ));
    }
}
