//! PNG plots (plotters, bitmap backend). Labels need a TrueType font: the first of
//! `$COUDEPTH_FONT` and the usual DejaVu / Liberation locations that exists is used.

use crate::error::{Error, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();

/// Registers a sans-serif font for plot labels (once per process).
pub fn ensure_font() -> Result<()> {
    let r = FONT.get_or_init(|| {
        let mut candidates: Vec<String> = std::env::var("COUDEPTH_FONT").into_iter().collect();
        candidates.extend(
            [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/TTF/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
                "/Library/Fonts/Arial.ttf",
            ]
            .map(String::from),
        );
        for c in candidates {
            if let Ok(bytes) = std::fs::read(&c) {
                let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, leaked).is_ok() {
                    return Ok(());
                }
            }
        }
        Err("no TrueType font found for plot labels (set COUDEPTH_FONT to a .ttf file)".to_string())
    });
    r.clone().map_err(Error::Training)
}

fn pe<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Data { path: path.to_path_buf(), message: format!("plot: {e}") }
}

/// The legend box every plot uses (upper right, translucent white).
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    path: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(pe(path))
}

/// A line series: name and (x, y) points.
pub type Series = (String, Vec<(f64, f64)>);

fn bounds(series: &[Series]) -> (f64, f64, f64, f64) {
    let mut b = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (_, pts) in series {
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
            }
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = ((b.3 - b.2) * 0.05).max(1e-6);
    (b.0, b.1.max(b.0 + 1e-6), b.2 - pad, b.3 + pad)
}

/// Line plot with a legend; `vlines` are drawn as grey vertical lines (e.g. true domain changes),
/// `points` as dots (e.g. replay admissions).
pub fn lines(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series], vlines: &[f64], points: &[Series]) -> Result<()> {
    ensure_font()?;
    let mut all = series.to_vec();
    all.extend_from_slice(points);
    let (x0, x1, y0, y1) = bounds(&all);
    let root = BitMapBackend::new(path, (960, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(pe(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(pe(path))?;
    chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 14)).draw().map_err(pe(path))?;
    for &v in vlines {
        chart.draw_series(LineSeries::new(vec![(v, y0), (v, y1)], BLACK.mix(0.35).stroke_width(2))).map_err(pe(path))?;
    }
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied().filter(|p| p.1.is_finite()), c.stroke_width(2)))
            .map_err(pe(path))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    for (i, (name, pts)) in points.iter().enumerate() {
        let c = Palette99::pick(series.len() + i).to_rgba();
        chart
            .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 3, c.filled())))
            .map_err(pe(path))?
            .label(name.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
    }
    legend(&mut chart, path)?;
    root.present().map_err(pe(path))
}

/// Grouped bar chart: one group per category, one bar per series.
pub fn bars(path: &Path, title: &str, y_label: &str, categories: &[String], series: &[(String, Vec<f64>)]) -> Result<()> {
    ensure_font()?;
    let ymax = series.iter().flat_map(|s| s.1.iter().copied()).filter(|v| v.is_finite()).fold(0.0f64, f64::max) * 1.15 + 1e-6;
    let n = categories.len().max(1);
    let k = series.len().max(1);
    let root = BitMapBackend::new(path, ((140 * n as u32).max(640), 480)).into_drawing_area();
    root.fill(&WHITE).map_err(pe(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(60)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..n as f64, 0.0..ymax)
        .map_err(pe(path))?;
    let cats = categories.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.26 { cats.get(i).cloned().unwrap_or_default() } else { String::new() }
        })
        .y_desc(y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(pe(path))?;
    let w = 0.8 / k as f64;
    for (j, (name, vals)) in series.iter().enumerate() {
        let c = Palette99::pick(j).to_rgba();
        chart
            .draw_series(vals.iter().enumerate().filter(|(_, v)| v.is_finite()).map(|(i, &v)| {
                let x = i as f64 + 0.1 + j as f64 * w;
                Rectangle::new([(x, 0.0), (x + w * 0.9, v)], c.filled())
            }))
            .map_err(pe(path))?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
    }
    legend(&mut chart, path)?;
    root.present().map_err(pe(path))
}
