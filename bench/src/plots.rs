//! Report plots, as PNG and SVG: accuracy against threshold per method, and the
//! median error per split bin. Text uses a TrueType font found on the system
//! (`$F2M_FONT`, else DejaVu Sans).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;

use crate::eval::{BinSummary, Evaluation};
use crate::metrics::Metric;

const SIZE: (u32, u32) = (720, 480);

/// Why a report's plots were not drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No font for the labels.
    #[error(transparent)]
    Font(#[from] FontError),
    /// plotters failed to draw.
    #[error("{0}")]
    Draw(String),
    /// A plot file could not be written.
    #[error(transparent)]
    Write(#[from] rgbd::Error),
}

/// Why there is no font for the plots' labels.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FontError {
    /// Neither `$F2M_FONT` nor DejaVu Sans exists.
    #[error("no TrueType font for plot labels: install fonts-dejavu-core or set F2M_FONT")]
    Missing,
    /// The font file could not be read.
    #[error("{}: {why}", path.display())]
    Unreadable {
        /// The font file.
        path: PathBuf,
        /// What the system said.
        why: String,
    },
    /// plotters refused the font.
    #[error("{}: not a usable font", .0.display())]
    Unusable(PathBuf),
}

/// A plotters error as a [`PlotError`].
fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Registers the labels' font once per process, or says why there is none.
fn font() -> Result<(), FontError> {
    static FONT: OnceLock<Result<(), FontError>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("F2M_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(
                [
                    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                    "/usr/share/fonts/TTF/DejaVuSans.ttf",
                    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                ]
                .map(PathBuf::from),
            )
            .collect();
        let path = candidates
            .iter()
            .find(|p| p.is_file())
            .ok_or(FontError::Missing)?;
        let bytes: &'static [u8] = Box::leak(
            std::fs::read(path)
                .map_err(|e| FontError::Unreadable {
                    path: path.clone(),
                    why: e.to_string(),
                })?
                .into_boxed_slice(),
        );
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| FontError::Unusable(path.clone()))
    })
    .clone()
}

/// Fraction (%) of pairs with error at most `t`, failures never counting.
fn curve(errors: &[Option<f64>], max: f64) -> Vec<(f64, f64)> {
    let n = errors.len().max(1) as f64;
    (0..=100)
        .map(|i| {
            let t = max * f64::from(i) / 100.0;
            let hits = errors.iter().filter(|e| e.is_some_and(|e| e <= t)).count();
            (t, 100.0 * hits as f64 / n)
        })
        .collect()
}

fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    eval: &Evaluation,
    metric: Metric,
    title: &str,
) -> Result<(), PlotError> {
    let max = metric.thresholds()[2];
    root.fill(&WHITE).map_err(draw_error)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max, 0.0..100.0)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(metric.title())
        .y_desc("accuracy (%)")
        .draw()
        .map_err(draw_error)?;
    for (k, name) in eval.methods.iter().enumerate() {
        let errors: Vec<Option<f64>> = eval
            .per_pair
            .iter()
            .filter(|p| &p.method == name)
            .map(|p| p.errors.map(|e| e.get(metric)))
            .collect();
        let color = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(curve(&errors, max), color.stroke_width(2)))
            .map_err(draw_error)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(draw_error)?;
    root.present().map_err(draw_error)
}

fn draw_bins<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    bins: &[BinSummary],
    metric: Metric,
    title: &str,
) -> Result<(), PlotError> {
    root.fill(&WHITE).map_err(draw_error)?;
    let top = bins
        .iter()
        .flat_map(|b| b.methods.iter().map(|(_, s)| s.get(metric).median))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-6)
        * 1.1;
    let labels: Vec<String> = bins
        .iter()
        .map(|b| format!("{} (n={})", b.label, b.pairs))
        .collect();
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..(bins.len() as f64 - 0.5), 0.0..top)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_labels(bins.len())
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(format!("median {}", metric.title()))
        .draw()
        .map_err(draw_error)?;
    let names: Vec<&String> = bins
        .first()
        .map(|b| b.methods.iter().map(|(n, _)| n).collect())
        .unwrap_or_default();
    for (k, name) in names.into_iter().enumerate() {
        let points: Vec<(f64, f64)> = bins
            .iter()
            .enumerate()
            .filter_map(|(i, b)| {
                let v = b
                    .methods
                    .iter()
                    .find(|(n, _)| n == name)?
                    .1
                    .get(metric)
                    .median;
                v.is_finite().then_some((i as f64, v))
            })
            .collect();
        let color = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))
            .map_err(draw_error)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        chart
            .draw_series(points.iter().map(|p| Circle::new(*p, 4, color.filled())))
            .map_err(draw_error)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(draw_error)?;
    root.present().map_err(draw_error)
}

/// Renders one plot (`$draw`, with the drawing area bound to `$root`) to
/// `<stem>.svg` and `<stem>.png`.
macro_rules! both {
    ($stem:expr, $root:ident => $draw:expr) => {{
        let stem: &Path = $stem;
        let mut svg = String::new();
        {
            let $root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            $draw?;
        }
        rgbd::io::atomic_write_bytes(&stem.with_extension("svg"), svg.as_bytes())?;
        let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let $root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            $draw?;
        }
        let img = image::RgbImage::from_raw(SIZE.0, SIZE.1, buf).expect("buffer size");
        rgbd::image::write_color(&stem.with_extension("png"), &img)?;
    }};
}

/// Writes every plot of an evaluation into `dir`; returns the files' stems.
pub fn write_plots(eval: &Evaluation, dir: &Path, title: &str) -> Result<Vec<PathBuf>, PlotError> {
    font()?;
    let mut written = Vec::new();
    for metric in Metric::ALL {
        let stem = dir.join(format!("accuracy_{}", metric.key()));
        let t = format!("{title}: accuracy vs threshold");
        both!(&stem, root => draw_curves(&root, eval, metric, &t));
        written.push(stem);
    }
    for (split, bins) in &eval.splits {
        if split == "all" {
            continue;
        }
        for metric in [Metric::RotationDeg, Metric::TranslationCm] {
            let stem = dir.join(format!("bins_{split}_{}", metric.key()));
            let t = format!("{title}: median error per {split} bin");
            both!(&stem, root => draw_bins(&root, bins, metric, &t));
            written.push(stem);
        }
    }
    Ok(written)
}
