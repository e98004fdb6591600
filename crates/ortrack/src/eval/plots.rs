//! Success and precision plots (PNG and SVG), trackers ranked in the legend
//! by their score, as the tracking papers draw them: `[65.0] ORTrack-DeiT`.
//!
//! PNG text is rendered with the DejaVu Sans font bundled in
//! `assets/fonts` (no system fontconfig needed); SVG text is laid out with
//! the same font's metrics and names the `sans-serif` family.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::analysis::TrackerScores;
use super::metrics::{center_thresholds, linspace_overlap_thresholds};
use super::results::write_atomic;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled font is a valid TrueType file; failing here would be a
        // build defect, and text would then be missing, not the plot.
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            tracing::error!(
                "bundled DejaVu Sans could not be registered; PNG text will be missing"
            );
        }
    });
}

/// Failure to draw or write a plot.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Drawing failed.
    #[error("drawing {path}: {why}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        why: String,
    },
    /// Writing failed.
    #[error(transparent)]
    Write(#[from] super::results::BoxFileError),
}

/// Which curve to plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlotKind {
    /// Success plot: success rate over overlap thresholds, legend by AUC.
    Success,
    /// Precision plot: precision over location-error thresholds, legend by Prec@20.
    Precision,
}

/// One plot ready to draw: a title and ranked series.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePlot {
    /// Which curve.
    pub kind: PlotKind,
    /// Title (e.g. "Success plots of OPE on UAV123").
    pub title: String,
    /// `(legend label, y values in percent)`, best first.
    pub series: Vec<(String, Vec<f64>)>,
}

impl CurvePlot {
    /// The plot of `kind` for the trackers of `scores`, ranked by their score.
    pub fn new(kind: PlotKind, benchmark: &str, scores: &[TrackerScores]) -> CurvePlot {
        let score = |t: &TrackerScores| match kind {
            PlotKind::Success => t.overall.auc,
            PlotKind::Precision => t.overall.precision,
        };
        let mut v: Vec<&TrackerScores> = scores.iter().collect();
        v.sort_by(|a, b| score(b).total_cmp(&score(a)));
        let series = v
            .into_iter()
            .map(|t| {
                let ys = match kind {
                    PlotKind::Success => t.overall.success_curve.clone(),
                    PlotKind::Precision => t.overall.precision_curve.clone(),
                };
                (format!("[{:.1}] {}", score(t), t.name), ys)
            })
            .collect();
        let what = match kind {
            PlotKind::Success => "Success",
            PlotKind::Precision => "Precision",
        };
        CurvePlot {
            kind,
            title: format!("{what} plots of OPE on {benchmark}"),
            series,
        }
    }

    fn xs(&self) -> Vec<f64> {
        match self.kind {
            PlotKind::Success => linspace_overlap_thresholds().to_vec(),
            PlotKind::Precision => center_thresholds().to_vec(),
        }
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        // Both backends measure text with the registered font.
        register_font();
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
        root.fill(&WHITE).map_err(e)?;
        let (x_max, x_label, legend_pos) = match self.kind {
            PlotKind::Success => (1.0, "Overlap threshold", SeriesLabelPosition::LowerLeft),
            PlotKind::Precision => (
                50.0,
                "Location error threshold (pixels)",
                SeriesLabelPosition::LowerRight,
            ),
        };
        let y_label = match self.kind {
            PlotKind::Success => "Success rate (%)",
            PlotKind::Precision => "Precision (%)",
        };
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x_max, 0.0..100.0)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let xs = self.xs();
        for (i, (label, ys)) in self.series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let style = ShapeStyle {
                color,
                filled: false,
                stroke_width: if i == 0 { 3 } else { 2 },
            };
            chart
                .draw_series(LineSeries::new(
                    xs.iter().copied().zip(ys.iter().copied()),
                    style,
                ))
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
        chart
            .configure_series_labels()
            .position(legend_pos)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        root.present().map_err(e)
    }

    /// The plot as an SVG document.
    pub fn to_svg(&self, size: (u32, u32)) -> Result<String, String> {
        let mut s = String::new();
        {
            let root = SVGBackend::with_string(&mut s, size).into_drawing_area();
            self.draw(&root)?;
        }
        Ok(s)
    }

    /// The plot as RGB pixels, `size.0 * size.1 * 3` bytes.
    pub fn to_rgb(&self, size: (u32, u32)) -> Result<Vec<u8>, String> {
        let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
            self.draw(&root)?;
        }
        Ok(buf)
    }

    /// Writes `<stem>.png` and `<stem>.svg` (atomically); returns both paths.
    pub fn write(&self, stem: &Path) -> Result<[PathBuf; 2], PlotError> {
        let size = (800u32, 600u32);
        let png_path = stem.with_extension("png");
        let svg_path = stem.with_extension("svg");
        let rgb = self.to_rgb(size).map_err(|why| PlotError::Draw {
            path: png_path.clone(),
            why,
        })?;
        let img =
            image::RgbImage::from_raw(size.0, size.1, rgb).ok_or_else(|| PlotError::Draw {
                path: png_path.clone(),
                why: "pixel buffer size".into(),
            })?;
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|e| PlotError::Draw {
                path: png_path.clone(),
                why: e.to_string(),
            })?;
        write_atomic(&png_path, &png)?;
        let svg = self.to_svg(size).map_err(|why| PlotError::Draw {
            path: svg_path.clone(),
            why,
        })?;
        write_atomic(&svg_path, svg.as_bytes())?;
        Ok([png_path, svg_path])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::Scores;

    fn ts(name: &str, auc: f64) -> TrackerScores {
        TrackerScores {
            name: name.into(),
            overall: Scores {
                auc,
                precision: auc + 10.0,
                norm_precision: None,
                op50: 0.0,
                op75: 0.0,
                fps: None,
                success_curve: (0..21)
                    .map(|i| 100.0 - i as f64 * 5.0 * auc / 100.0)
                    .collect(),
                precision_curve: (0..51).map(|i| i as f64 * 2.0).collect(),
                norm_precision_curve: None,
            },
        }
    }

    #[test]
    fn legend_ranks_and_png_has_text() {
        let p = CurvePlot::new(PlotKind::Success, "UAV123", &[ts("B", 40.0), ts("A", 65.0)]);
        assert_eq!(p.series[0].0, "[65.0] A");
        assert_eq!(p.series[1].0, "[40.0] B");
        let svg = p.to_svg((400, 300)).unwrap();
        assert!(svg.contains("[65.0] A") && svg.contains("Overlap threshold"));
        // Text pixels: the caption band (rows 0..30) must contain dark pixels,
        // which only the bundled font can have drawn (no line crosses it).
        let (w, h) = (400usize, 300usize);
        let rgb = p.to_rgb((w as u32, h as u32)).unwrap();
        let dark = (0..30 * w)
            .filter(|&i| rgb[3 * i] < 100 && rgb[3 * i + 1] < 100)
            .count();
        assert!(dark > 20, "no caption text rendered ({dark} dark pixels)");
        let d = tempfile::tempdir().unwrap();
        let [png, svg] = p.write(&d.path().join("success")).unwrap();
        assert!(png.is_file() && svg.is_file());
        assert_eq!(image::open(&png).unwrap().width(), 800);
        assert_eq!(rgb.len(), w * h * 3);
    }
}
