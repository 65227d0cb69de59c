//! The evaluation's charts: grouped bars with error bars, box plots, and lines, for the
//! methods side by side. Each is written as PNG and SVG.

use std::path::Path;

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::style::{FAMILY, colour_of, drawing_error, render};

/// Axis titles and the chart's title.
pub struct Labels<'a> {
    /// Title.
    pub title: &'a str,
    /// x axis.
    pub x: &'a str,
    /// y axis.
    pub y: &'a str,
}

/// One series of a grouped chart: a value (with a 95% half-width) per category, or
/// none.
pub struct BarSeries {
    /// Legend name.
    pub name: String,
    /// Per category.
    pub values: Vec<Option<(f64, f64)>>,
}

/// One series of a box plot: the values per category.
pub struct BoxSeries {
    /// Legend name.
    pub name: String,
    /// Per category.
    pub values: Vec<Vec<f64>>,
}

/// One series of a line chart: (x, y) points, and points to mark as failures.
pub struct LineSeriesData {
    /// Legend name.
    pub name: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// Points drawn as crosses (e.g. failed episodes).
    pub marked: Vec<(f64, f64)>,
}

type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The mesh of a chart whose x axis has one category per integer position.
fn category_axis<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    categories: &[String],
    labels: &Labels,
    y_span: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let cats = categories.to_vec();
    let decimals = y_decimals(y_span);
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(categories.len())
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < cats.len() {
                cats[i as usize].clone()
            } else {
                String::new()
            }
        })
        .x_desc(labels.x)
        .y_desc(labels.y)
        .y_label_formatter(&|y| format!("{y:.decimals$}"))
        .label_style((FAMILY, 15))
        .draw()
        .map_err(drawing_error)
}

/// The decimals a y axis spanning `span` needs for its labels (about ten ticks, a tenth
/// of the span apart) to differ, and no more: costs of 17 700–18 100 need none, success
/// shares of 0–1 one, losses of 0–0.5 two.
fn y_decimals(span: f64) -> usize {
    (1.0 - span.log10().floor()).clamp(0.0, 4.0) as usize
}

/// Width of the y axis's labels and title (pixels): room for "17 850" and the title
/// beside it.
const Y_LABEL_AREA: u32 = 85;

/// Width of the legend beside a chart (pixels).
const LEGEND_WIDTH: u32 = 250;

/// Splits a chart's area into the plot and, on its right, the legend's panel, so that
/// the legend never covers the data.
fn plot_and_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let width = area.dim_in_pixel().0;
    area.split_horizontally(width.saturating_sub(LEGEND_WIDTH))
}

/// The legend in its panel: a swatch of each series' colour ([`colour_of`]) and its
/// name, top down.
fn legend_panel<'a, DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    names: impl Iterator<Item = &'a str>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    for (i, name) in names.enumerate() {
        let colour = colour_of(name, i);
        let y = 60 + 24 * i as i32;
        panel
            .draw(&Rectangle::new([(8, y - 6), (28, y + 6)], colour.filled()))
            .map_err(drawing_error)?;
        panel
            .draw(&Text::new(
                name.to_string(),
                (36, y - 8),
                (FAMILY, 14).into_font(),
            ))
            .map_err(drawing_error)?;
    }
    Ok(())
}

/// Grouped dots with their 95% intervals, one group per category, on an axis scaled to
/// the data.
pub fn bars(
    stem: &Path,
    labels: &Labels,
    categories: &[String],
    series: &[BarSeries],
) -> Result<()> {
    render!(stem, (900, 560), draw_bars(labels, categories, series))
}

fn draw_bars<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &Labels,
    categories: &[String],
    series: &[BarSeries],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE).map_err(drawing_error)?;
    let (plot, panel) = plot_and_legend(area);
    // The axis spans the values and their intervals (not from zero), so that
    // differences of a few per cent are visible.
    let ends = || {
        series
            .iter()
            .flat_map(|s| s.values.iter().flatten())
            .flat_map(|&(v, h)| {
                let h = if h.is_finite() { h } else { 0.0 };
                [v - h, v + h]
            })
    };
    let lo = ends().fold(f64::INFINITY, f64::min);
    let hi = ends().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let pad = ((hi - lo) * 0.1).max(1e-3);
    let n = categories.len() as f64;
    let mut chart = ChartBuilder::on(&plot)
        .caption(labels.title, (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(-0.5..n - 0.5, (lo - pad)..(hi + pad))
        .map_err(drawing_error)?;
    category_axis(&mut chart, categories, labels, hi - lo + 2.0 * pad)?;
    let width = 0.8 / series.len().max(1) as f64;
    for (s_index, s) in series.iter().enumerate() {
        let colour = colour_of(&s.name, s_index);
        let offset = -0.4 + width * (s_index as f64 + 0.5);
        let dots = s.values.iter().enumerate().filter_map(|(i, v)| {
            let (value, _) = (*v)?;
            Some(Circle::new((i as f64 + offset, value), 5, colour.filled()))
        });
        chart.draw_series(dots).map_err(drawing_error)?;
        let whiskers = s.values.iter().enumerate().filter_map(|(i, v)| {
            let (value, half) = (*v)?;
            if !half.is_finite() {
                return None;
            }
            let x = i as f64 + offset;
            Some(PathElement::new(
                vec![(x, value - half), (x, value + half)],
                colour.stroke_width(2),
            ))
        });
        chart.draw_series(whiskers).map_err(drawing_error)?;
    }
    legend_panel(&panel, series.iter().map(|s| s.name.as_str()))?;
    area.present().map_err(drawing_error)?;
    Ok(())
}

/// Box plots (quartiles, whiskers at the extremes, every value as a dot), one group
/// per category.
pub fn boxes(
    stem: &Path,
    labels: &Labels,
    categories: &[String],
    series: &[BoxSeries],
) -> Result<()> {
    render!(stem, (900, 560), draw_boxes(labels, categories, series))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn draw_boxes<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &Labels,
    categories: &[String],
    series: &[BoxSeries],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE).map_err(drawing_error)?;
    let (plot, panel) = plot_and_legend(area);
    let all: Vec<f64> = series
        .iter()
        .flat_map(|s| s.values.iter().flatten().copied())
        .collect();
    let (lo, hi) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let pad = ((hi - lo) * 0.1).max(1.0);
    let n = categories.len() as f64;
    let mut chart = ChartBuilder::on(&plot)
        .caption(labels.title, (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(-0.5..n - 0.5, (lo - pad)..(hi + pad))
        .map_err(drawing_error)?;
    category_axis(&mut chart, categories, labels, hi - lo + 2.0 * pad)?;
    let width = 0.8 / series.len().max(1) as f64;
    for (s_index, s) in series.iter().enumerate() {
        let colour = colour_of(&s.name, s_index);
        let offset = -0.4 + width * (s_index as f64 + 0.5);
        let mut elements: Vec<DynElement<'static, DB, (f64, f64)>> = Vec::new();
        for (i, values) in s.values.iter().enumerate() {
            if values.is_empty() {
                continue;
            }
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let (q1, q2, q3) = (
                quantile(&sorted, 0.25),
                quantile(&sorted, 0.5),
                quantile(&sorted, 0.75),
            );
            let x = i as f64 + offset;
            let half = width * 0.4;
            elements.push(
                Rectangle::new([(x - half, q1), (x + half, q3)], colour.mix(0.35).filled())
                    .into_dyn(),
            );
            elements.push(
                Rectangle::new([(x - half, q1), (x + half, q3)], colour.stroke_width(2)).into_dyn(),
            );
            elements.push(
                PathElement::new(vec![(x - half, q2), (x + half, q2)], BLACK.stroke_width(2))
                    .into_dyn(),
            );
            elements.push(
                PathElement::new(vec![(x, sorted[0]), (x, q1)], colour.stroke_width(1)).into_dyn(),
            );
            elements.push(
                PathElement::new(
                    vec![(x, q3), (x, sorted[sorted.len() - 1])],
                    colour.stroke_width(1),
                )
                .into_dyn(),
            );
            for &v in &sorted {
                elements.push(Circle::new((x, v), 2, colour.filled()).into_dyn());
            }
        }
        chart.draw_series(elements).map_err(drawing_error)?;
    }
    legend_panel(&panel, series.iter().map(|s| s.name.as_str()))?;
    area.present().map_err(drawing_error)?;
    Ok(())
}

/// Lines with dots, and crosses at the marked points.
pub fn lines(stem: &Path, labels: &Labels, series: &[LineSeriesData]) -> Result<()> {
    render!(stem, (900, 560), draw_lines(labels, series))
}

fn draw_lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &Labels,
    series: &[LineSeriesData],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE).map_err(drawing_error)?;
    let (plot, panel) = plot_and_legend(area);
    let points = || series.iter().flat_map(|s| s.points.iter().chain(&s.marked));
    let (x0, x1) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.0), b.max(p.0))
    });
    let (y0, y1) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.1), b.max(p.1))
    });
    let (x0, x1) = if x0.is_finite() {
        (x0, x1.max(x0 + 1.0))
    } else {
        (0.0, 1.0)
    };
    let (y0, y1) = if y0.is_finite() { (y0, y1) } else { (0.0, 1.0) };
    let pad = ((y1 - y0) * 0.1).max(1e-3);
    let mut chart = ChartBuilder::on(&plot)
        .caption(labels.title, (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x0 - 0.5..x1 + 0.5, (y0 - pad)..(y1 + pad))
        .map_err(drawing_error)?;
    // Counts (epochs, obstacles) are labelled as whole numbers.
    let whole = series
        .iter()
        .flat_map(|s| s.points.iter().chain(&s.marked))
        .all(|p| p.0.fract() == 0.0);
    let decimals = y_decimals(y1 - y0 + 2.0 * pad);
    chart
        .configure_mesh()
        .x_desc(labels.x)
        .y_desc(labels.y)
        .x_label_formatter(&|x| {
            if !whole {
                format!("{x}")
            } else if (x - x.round()).abs() < 1e-9 {
                format!("{x:.0}")
            } else {
                // A tick between two counts gets no label (it would repeat one).
                String::new()
            }
        })
        .y_label_formatter(&|y| format!("{y:.decimals$}"))
        .label_style((FAMILY, 15))
        .draw()
        .map_err(drawing_error)?;
    for (i, s) in series.iter().enumerate() {
        let colour = colour_of(&s.name, i);
        chart
            .draw_series(LineSeries::new(s.points.clone(), colour.stroke_width(2)))
            .map_err(drawing_error)?;
        chart
            .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
            .map_err(drawing_error)?;
        chart
            .draw_series(
                s.marked
                    .iter()
                    .map(|&p| Cross::new(p, 6, colour.stroke_width(2))),
            )
            .map_err(drawing_error)?;
    }
    legend_panel(&panel, series.iter().map(|s| s.name.as_str()))?;
    area.present().map_err(drawing_error)?;
    Ok(())
}

/// One series of a cost–time front: (ms per step, value) points labelled by their K.
pub struct FrontSeries {
    /// Legend name.
    pub name: String,
    /// (x, y, K).
    pub points: Vec<(f64, f64, usize)>,
    /// Drawn as a line through its points (a baseline's front) or as points only.
    pub line: bool,
}

/// A cost–time front: values against milliseconds per step on a log axis, baselines as
/// lines, the learned variants as labelled points.
pub fn front(stem: &Path, labels: &Labels, series: &[FrontSeries]) -> Result<()> {
    render!(stem, (1000, 620), draw_front(labels, series))
}

fn draw_front<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &Labels,
    series: &[FrontSeries],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE).map_err(drawing_error)?;
    let (plot, panel) = plot_and_legend(area);
    let all = || series.iter().flat_map(|s| s.points.iter());
    let fold = |f: fn(&(f64, f64, usize)) -> f64| {
        all()
            .map(f)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            })
    };
    let (x0, x1) = fold(|p| p.0);
    let (y0, y1) = fold(|p| p.1);
    let (x0, x1) = if x0.is_finite() && x0 > 0.0 {
        (x0 / 1.3, x1 * 1.3)
    } else {
        (1e-3, 1.0)
    };
    let (y0, y1) = if y0.is_finite() { (y0, y1) } else { (0.0, 1.0) };
    let pad = ((y1 - y0) * 0.08).max(1e-3);
    let decimals = y_decimals(y1 - y0 + 2.0 * pad);
    let mut chart = ChartBuilder::on(&plot)
        .caption(labels.title, (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(
            (x0..x1).log_scale().with_key_points(log_ticks(x0, x1)),
            (y0 - pad)..(y1 + pad),
        )
        .map_err(drawing_error)?;
    chart
        .configure_mesh()
        .x_desc(labels.x)
        .y_desc(labels.y)
        .x_label_formatter(&|x| significant(*x, 2))
        .y_label_formatter(&|y| format!("{y:.decimals$}"))
        .label_style((FAMILY, 15))
        .draw()
        .map_err(drawing_error)?;
    for (i, s) in series.iter().enumerate() {
        let colour = colour_of(&s.name, i);
        let xy: Vec<(f64, f64)> = s.points.iter().map(|p| (p.0, p.1)).collect();
        if s.line {
            chart
                .draw_series(LineSeries::new(xy.clone(), colour.stroke_width(2)))
                .map_err(drawing_error)?;
            chart
                .draw_series(xy.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(drawing_error)?;
        } else {
            chart
                .draw_series(
                    xy.iter()
                        .map(|&p| TriangleMarker::new(p, 8, colour.filled())),
                )
                .map_err(drawing_error)?;
        }
        // The label beside its marker, not on it.
        chart
            .draw_series(s.points.iter().map(|&(x, y, k)| {
                EmptyElement::at((x, y))
                    + Text::new(
                        format!("{k}"),
                        (7, -14),
                        (FAMILY, 12).into_font().color(&colour),
                    )
            }))
            .map_err(drawing_error)?;
    }
    legend_panel(&panel, series.iter().map(|s| s.name.as_str()))?;
    area.present().map_err(drawing_error)?;
    Ok(())
}

/// Ticks for a log axis over [lo, hi]: the 1–2–5 steps of every decade inside it, or
/// (where fewer than three fall inside, as on a narrow range) six geometric steps.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let first = lo.log10().floor() as i32;
    let last = hi.log10().ceil() as i32;
    let ticks: Vec<f64> = (first..=last)
        .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e)))
        .filter(|t| (lo..=hi).contains(t))
        .collect();
    if ticks.len() >= 3 {
        return ticks;
    }
    (0..6)
        .map(|i| lo * (hi / lo).powf((i as f64 + 0.5) / 6.0))
        .collect()
}

/// `x` with `digits` significant digits (no exponent).
fn significant(x: f64, digits: i32) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let decimals = (digits - 1 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::{colour_of, log_ticks, significant, y_decimals};

    #[test]
    fn y_labels_take_the_decimals_their_span_needs() {
        assert_eq!(y_decimals(450.0), 0); // racing costs
        assert_eq!(y_decimals(1.2), 1); // success shares
        assert_eq!(y_decimals(0.5), 2); // losses
        assert_eq!(y_decimals(1e-6), 4);
    }

    #[test]
    fn log_axes_get_ticks_on_narrow_and_wide_ranges() {
        let wide = log_ticks(0.004, 0.9);
        let expected = [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5];
        assert_eq!(wide.len(), expected.len());
        assert!(
            wide.iter()
                .zip(expected)
                .all(|(t, e)| (t / e - 1.0).abs() < 1e-9)
        );
        let narrow = log_ticks(1.4, 3.1);
        assert_eq!(narrow.len(), 6);
        assert!(narrow.iter().all(|t| (1.4..=3.1).contains(t)));
        assert!(narrow.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(significant(1.8692, 2), "1.9");
        assert_eq!(significant(0.0406, 2), "0.041");
        assert_eq!(significant(12.3, 2), "12");
    }

    #[test]
    fn every_method_has_a_colour_of_its_own_in_every_figure() {
        let methods = tmppi_learn::method::Method::ALL;
        let colours: Vec<(u8, u8, u8)> = methods
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let c = colour_of(m.name(), i);
                (c.0, c.1, c.2)
            })
            .collect();
        for (i, a) in colours.iter().enumerate() {
            for (j, b) in colours.iter().enumerate().take(i) {
                assert_ne!(a, b, "{} and {}", methods[i].name(), methods[j].name());
            }
        }
        // The same method keeps its colour whatever its position in a figure.
        assert_eq!(colour_of("MPPI", 0), colour_of("MPPI", 5));
    }
}
