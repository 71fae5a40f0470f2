//! Simple charts as images: histograms, horizontal bar charts and line plots with axes, tick
//! labels, a title and a legend, drawn with [`crate::picture::draw`] and the crate's text module. Line plots
//! mark each series' points with its own marker shape, may label points, keep the legend on an
//! opaque box where it covers the fewest points, and take a linear or logarithmic y axis.
//! Enough for a person to check a distribution or a training curve; save with
//! [`RgbImage::save`].

use image::{Rgb, RgbImage};

use crate::picture::draw::{self, Marker, Rect};
use crate::picture::text::{self, LabelColors, LabelPlacer, Style};

/// How values map onto the y axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scale {
    /// Equal differences, equal distances.
    #[default]
    Linear,
    /// Equal ratios, equal distances: for values spanning decades, where one curve would
    /// flatten the others. Values at or below zero are left out.
    Log,
}

/// What every chart has: its size, its title, its axis names and its y scale.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Drawn centred above the plot area.
    pub title: String,
    /// Drawn under the x axis; name the unit, e.g. "true depth (m)".
    pub x_label: String,
    /// Drawn above the y axis; name the unit.
    pub y_label: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The y axis of line plots (histograms and bar charts are always linear).
    pub y_scale: Scale,
}

impl Chart {
    /// A 640x400 chart with a linear y axis.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Chart {
        Chart {
            title: title.to_string(),
            x_label: x_label.to_string(),
            y_label: y_label.to_string(),
            width: 640,
            height: 400,
            y_scale: Scale::Linear,
        }
    }
}

/// One line of a line plot.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// Shown in the legend.
    pub name: &'a str,
    /// `(x, y)` points, joined in the given order; non-finite points break the line.
    pub points: &'a [(f64, f64)],
    /// Line and marker colour.
    pub color: Rgb<u8>,
    /// Drawn at the points (at evenly spaced ones when there are many) and in the legend.
    pub marker: Marker,
    /// `(low, high)` ends of a vertical bar at each point, e.g. quartiles (empty: none).
    pub bars: &'a [(f64, f64)],
    /// Text written beside each point, e.g. a parameter's value (empty: none).
    pub labels: &'a [String],
}

impl<'a> Series<'a> {
    /// A series without bars or point labels.
    pub fn new(
        name: &'a str,
        points: &'a [(f64, f64)],
        color: Rgb<u8>,
        marker: Marker,
    ) -> Series<'a> {
        Series {
            name,
            points,
            color,
            marker,
            bars: &[],
            labels: &[],
        }
    }
}

/// Where a line plot put its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct LinesLayout {
    /// The area inside the axes.
    pub plot_area: Rect,
    /// The legend's box, when there is a named series.
    pub legend: Option<Rect>,
    /// The boxes of the point labels, in the order of the series and their points.
    pub point_labels: Vec<Rect>,
}

const BACKGROUND: Rgb<u8> = Rgb([255, 255, 255]);
const INK: Rgb<u8> = Rgb([30, 30, 30]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);
const LEGEND_EDGE: Rgb<u8> = Rgb([170, 170, 170]);
/// The fill of histogram and bar-chart bars.
pub const BAR: Rgb<u8> = Rgb([70, 120, 190]);
const TITLE: Style = Style::bold(17.0);
const AXIS_LABEL: Style = Style::regular(14.0);
const TICK: Style = Style::regular(13.0);
const LEGEND: Style = Style::regular(13.0);
const POINT_LABEL: Style = Style::regular(12.0);
const LINE_WIDTH: f64 = 1.8;
const MARKER_RADIUS: f64 = 4.0;
/// A series with more points than this has markers at about this many of them.
const MAX_MARKERS: usize = 30;
/// The opacity of the legend's box: lines behind it show only as a trace.
const LEGEND_OPACITY: f32 = 0.94;
/// Legend's inner margin, and its distance from the axes.
const LEGEND_MARGIN: i64 = 8;
/// Width of a legend entry's line sample.
const SWATCH: i64 = 26;

/// Tick positions at 1, 2 or 5 times a power of ten, covering `[lo, hi]` with at most about
/// `max_ticks` ticks; empty for an empty or non-finite range.
pub fn nice_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo || max_ticks == 0 {
        return Vec::new();
    }
    let raw = (hi - lo) / max_ticks as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// Ticks of a logarithmic axis over `[lo, hi]` (both > 0): 1, 2 and 5 times each power of ten
/// when the range spans at most three decades, the powers of ten alone beyond; linear ticks
/// when fewer than two of those fall inside.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || lo <= 0.0 || hi <= lo {
        return Vec::new();
    }
    let (first, last) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let multiples: &[f64] = if (hi / lo).log10() <= 3.0 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    let ticks: Vec<f64> = (first..=last)
        .flat_map(|e| multiples.iter().map(move |m| m * 10f64.powi(e)))
        .filter(|t| (lo..=hi).contains(t))
        .collect();
    if ticks.len() >= 2 {
        ticks
    } else {
        nice_ticks(lo, hi, 4)
    }
}

/// Formats a tick value with as many decimals as `step` (the spacing, or for a log axis the
/// value itself) needs.
fn tick_text(value: f64, step: f64) -> String {
    let decimals = if step > 0.0 && step < 1.0 {
        (-step.log10().floor()) as usize
    } else {
        0
    };
    let s = format!("{value:.decimals$}");
    match s.strip_prefix('-') {
        Some(magnitude) if magnitude.chars().all(|c| c == '0' || c == '.') => magnitude.to_string(),
        // A typographic minus, as wide as a plus and as the digits.
        Some(magnitude) => format!("\u{2212}{magnitude}"),
        None => s,
    }
}

/// The plot area of a chart and the mapping of data values into it.
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    y_scale: Scale,
    area: Rect,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        let a = &self.area;
        a.left as f64 + (x - self.x0) / (self.x1 - self.x0) * (a.right - a.left) as f64
    }

    /// The row of `y`; NaN for a value a log axis cannot show.
    fn py(&self, y: f64) -> f64 {
        let t = |v: f64| match self.y_scale {
            Scale::Linear => v,
            Scale::Log if v > 0.0 => v.log10(),
            Scale::Log => f64::NAN,
        };
        let a = &self.area;
        a.bottom as f64
            - (t(y) - t(self.y0)) / (t(self.y1) - t(self.y0)) * (a.bottom - a.top) as f64
    }
}

/// Which axes get numeric ticks; the other is left to the caller (category names).
#[derive(PartialEq)]
enum Ticks {
    Both,
    XOnly,
    None,
}

/// The y ticks of a range with their labels.
fn y_ticks(y: (f64, f64), scale: Scale) -> Vec<(f64, String)> {
    match scale {
        Scale::Linear => {
            let t = nice_ticks(y.0, y.1, 8);
            let step = if t.len() > 1 { t[1] - t[0] } else { 1.0 };
            t.into_iter().map(|v| (v, tick_text(v, step))).collect()
        }
        Scale::Log => log_ticks(y.0, y.1)
            .into_iter()
            .map(|v| (v, tick_text(v, v)))
            .collect(),
    }
}

/// The plot area of a chart with these ranges and its y ticks: the left margin fits the y tick
/// labels, or is `left` when given (for category names).
fn frame(
    chart: &Chart,
    x: (f64, f64),
    y: (f64, f64),
    y_scale: Scale,
    ticks: &Ticks,
    left: Option<i64>,
) -> (Frame, Vec<(f64, String)>) {
    let (w, h) = (chart.width.max(64) as i64, chart.height.max(64) as i64);
    let yt = if *ticks == Ticks::Both {
        y_ticks(y, y_scale)
    } else {
        Vec::new()
    };
    let tick_width = yt
        .iter()
        .map(|(_, s)| text::size(s, TICK).0)
        .max()
        .unwrap_or(0);
    let (_, title_h) = text::size(&chart.title, TITLE);
    let (_, label_h) = text::size(&chart.y_label, AXIS_LABEL);
    let (_, tick_h) = text::size("0", TICK);
    let top = 8 + title_h + 6 + label_h + 8;
    let left = left.unwrap_or(tick_width + 16).clamp(24, w / 2);
    let bottom = h - (6 + tick_h + 6 + label_h + 8);
    let f = Frame {
        x0: x.0,
        x1: x.1,
        y0: y.0,
        y1: y.1,
        y_scale,
        area: Rect::new(left, top.min(bottom - 8), w - 20, bottom),
    };
    (f, yt)
}

/// Draws the background, title, axis names, grid and ticks of `f`.
fn draw_axes(chart: &Chart, f: &Frame, yt: &[(f64, String)], ticks: &Ticks) -> RgbImage {
    let mut img = RgbImage::from_pixel(chart.width.max(64), chart.height.max(64), BACKGROUND);
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (_, title_h) = text::size(&chart.title, TITLE);
    let (_, label_h) = text::size(&chart.y_label, AXIS_LABEL);
    let a = f.area;
    text::draw_centred(&mut img, w / 2, 8, &chart.title, TITLE, INK);
    text::draw(
        &mut img,
        8,
        8 + title_h + 6,
        &chart.y_label,
        AXIS_LABEL,
        INK,
    );
    text::draw_centred(
        &mut img,
        (a.left + a.right) / 2,
        h - 8 - label_h,
        &chart.x_label,
        AXIS_LABEL,
        INK,
    );
    for (t, s) in yt {
        let py = f.py(*t).round() as i64;
        draw::fill_rect(&mut img, a.left, py, a.right, py, GRID, 1.0);
        draw::fill_rect(&mut img, a.left - 4, py, a.left, py, INK, 1.0);
        let (tw, th) = text::size(s, TICK);
        text::draw(&mut img, a.left - 7 - tw, py - th / 2, s, TICK, INK);
    }
    if *ticks != Ticks::None {
        let xt = nice_ticks(f.x0, f.x1, 8);
        let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
        for &t in &xt {
            let px = f.px(t).round() as i64;
            draw::fill_rect(&mut img, px, a.bottom, px, a.bottom + 4, INK, 1.0);
            text::draw_centred(&mut img, px, a.bottom + 6, &tick_text(t, xstep), TICK, INK);
        }
    }
    img
}

/// [`frame`] and [`draw_axes`] together.
fn axes(
    chart: &Chart,
    x: (f64, f64),
    y: (f64, f64),
    y_scale: Scale,
    ticks: Ticks,
    left: Option<i64>,
) -> (RgbImage, Frame) {
    let (f, yt) = frame(chart, x, y, y_scale, &ticks, left);
    (draw_axes(chart, &f, &yt, &ticks), f)
}

fn frame_lines(img: &mut RgbImage, f: &Frame) {
    let a = &f.area;
    draw::fill_rect(img, a.left, a.top, a.left, a.bottom, INK, 1.0);
    draw::fill_rect(img, a.left, a.bottom, a.right, a.bottom, INK, 1.0);
}

fn no_data(chart: &Chart) -> RgbImage {
    let (mut img, f) = axes(
        chart,
        (0.0, 1.0),
        (0.0, 1.0),
        Scale::Linear,
        Ticks::None,
        None,
    );
    frame_lines(&mut img, &f);
    let a = f.area;
    let style = Style::regular(20.0);
    let (_, th) = text::size("no data", style);
    text::draw_centred(
        &mut img,
        (a.left + a.right) / 2,
        (a.top + a.bottom - th) / 2,
        "no data",
        style,
        INK,
    );
    img
}

/// A histogram: bar `i` spans `edges[i]..edges[i + 1]` with height `counts[i]`, so `edges` has
/// one more entry than `counts`. Non-finite or unsorted input gives a chart saying "no data".
pub fn histogram(chart: &Chart, edges: &[f64], counts: &[f64]) -> RgbImage {
    let valid = edges.len() == counts.len() + 1
        && !counts.is_empty()
        && edges.iter().all(|e| e.is_finite())
        && edges.windows(2).all(|w| w[0] < w[1])
        && counts.iter().all(|c| c.is_finite() && *c >= 0.0);
    if !valid {
        return no_data(chart);
    }
    let top = counts.iter().cloned().fold(0.0, f64::max).max(1.0) * 1.05;
    let (mut img, f) = axes(
        chart,
        (edges[0], edges[edges.len() - 1]),
        (0.0, top),
        Scale::Linear,
        Ticks::Both,
        None,
    );
    for (i, &c) in counts.iter().enumerate() {
        let (a, b) = (
            f.px(edges[i]).round() as i64,
            f.px(edges[i + 1]).round() as i64,
        );
        let y = f.py(c).round() as i64;
        if c > 0.0 {
            draw::fill_rect(&mut img, a + 1, y, b - 1, f.area.bottom, BAR, 1.0);
        }
    }
    frame_lines(&mut img, &f);
    img
}

/// Horizontal bars, one per name, each labelled with its value: for counts per category,
/// where long names would not fit under vertical bars.
pub fn bars(chart: &Chart, names: &[&str], values: &[f64]) -> RgbImage {
    if names.is_empty()
        || names.len() != values.len()
        || values.iter().any(|v| !v.is_finite() || *v < 0.0)
    {
        return no_data(chart);
    }
    let name_width = names
        .iter()
        .map(|n| text::size(n, TICK).0)
        .max()
        .unwrap_or(0);
    let most = values.iter().cloned().fold(0.0, f64::max).max(1.0);
    // Room on the right for the value written after the longest bar.
    let (mut img, f) = axes(
        chart,
        (0.0, most * 1.2),
        (0.0, 1.0),
        Scale::Linear,
        Ticks::XOnly,
        Some(name_width + 14),
    );
    let a = f.area;
    let slot = (a.bottom - a.top) as f64 / names.len() as f64;
    for (i, (name, &v)) in names.iter().zip(values).enumerate() {
        let y0 = (a.top as f64 + i as f64 * slot + 0.15 * slot).round() as i64;
        let y1 = (a.top as f64 + (i + 1) as f64 * slot - 0.15 * slot).round() as i64;
        let x1 = f.px(v).round() as i64;
        if v > 0.0 {
            draw::fill_rect(&mut img, a.left + 1, y0, x1, y1.max(y0), BAR, 1.0);
        }
        let (nw, th) = text::size(name, TICK);
        let cy = (y0 + y1) / 2 - th / 2;
        text::draw(&mut img, a.left - 7 - nw, cy, name, TICK, INK);
        let value = if v.fract() == 0.0 {
            format!("{v}")
        } else {
            format!("{v:.3}")
        };
        text::draw(&mut img, x1 + 4, cy, &value, TICK, INK);
    }
    frame_lines(&mut img, &f);
    img
}

/// The indices of the points of a series that get a marker: all of a short series, about
/// `MAX_MARKERS` evenly spaced ones of a long one.
fn marked(points: usize) -> impl Iterator<Item = usize> {
    let every = points.div_ceil(MAX_MARKERS).max(1);
    (0..points).step_by(every)
}

/// The range of the values a scale can show, over the finite points and bars of `series`.
fn data_range(series: &[Series], y_scale: Scale) -> Option<((f64, f64), (f64, f64))> {
    let shown = |y: f64| y.is_finite() && (y_scale == Scale::Linear || y > 0.0);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in series {
        for &(x, y) in s.points.iter().filter(|(x, y)| x.is_finite() && shown(*y)) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        for &(low, high) in s.bars {
            for v in [low, high].into_iter().filter(|v| shown(*v)) {
                y0 = y0.min(v);
                y1 = y1.max(v);
            }
        }
    }
    (x0 <= x1).then_some(((x0, x1), (y0, y1)))
}

/// How many of the plotted points and line samples of `series` fall inside `rect`: what a
/// legend there would hide.
fn covered(f: &Frame, series: &[Series], rect: &Rect) -> usize {
    let mut n = 0;
    for s in series {
        let pixels: Vec<(f64, f64)> = s.points.iter().map(|&(x, y)| (f.px(x), f.py(y))).collect();
        for w in pixels.windows(2) {
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            if ![ax, ay, bx, by].iter().all(|v| v.is_finite()) {
                continue;
            }
            let steps = ((bx - ax).abs().max((by - ay).abs()) / 3.0)
                .ceil()
                .clamp(1.0, 1e4) as usize;
            n += (0..=steps)
                .filter(|&i| {
                    let t = i as f64 / steps as f64;
                    let (x, y) = (ax + t * (bx - ax), ay + t * (by - ay));
                    rect.contains(x.round() as i64, y.round() as i64)
                })
                .count();
        }
        n += 10
            * pixels
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .filter(|(x, y)| rect.contains(x.round() as i64, y.round() as i64))
                .count();
    }
    n
}

/// The legend's box at the corner of the plot area where it hides the fewest points (ties go
/// to the first of top right, top left, bottom right, bottom left), and what it hides there.
fn legend_rect(f: &Frame, series: &[Series]) -> Option<(Rect, usize)> {
    let named: Vec<&Series> = series.iter().filter(|s| !s.name.is_empty()).collect();
    if named.is_empty() {
        return None;
    }
    let (_, row_h) = text::size("Ag", LEGEND);
    let text_w = named
        .iter()
        .map(|s| text::size(s.name, LEGEND).0)
        .max()
        .unwrap_or(0);
    let w = LEGEND_MARGIN + SWATCH + 6 + text_w + LEGEND_MARGIN;
    let h = LEGEND_MARGIN + named.len() as i64 * (row_h + 2);
    let a = f.area;
    let (l, r) = (a.left + LEGEND_MARGIN, a.right - LEGEND_MARGIN - w + 1);
    let (t, b) = (a.top + LEGEND_MARGIN, a.bottom - LEGEND_MARGIN - h + 1);
    [(r, t), (l, t), (r, b), (l, b)]
        .into_iter()
        .map(|(x, y)| {
            let rect = Rect::new(x, y, x + w - 1, y + h - 1);
            (rect, covered(f, series, &rect))
        })
        .min_by_key(|(_, hidden)| *hidden)
}

/// The y range raised at the top so that the data fill only the plot area's lower
/// `1 - fraction`: room for a legend above every point.
fn headroom(y: (f64, f64), scale: Scale, fraction: f64) -> (f64, f64) {
    let keep = 1.0 - fraction.clamp(0.0, 0.6);
    match scale {
        Scale::Linear => (y.0, y.0 + (y.1 - y.0) / keep),
        Scale::Log => {
            let (lo, hi) = (y.0.log10(), y.1.log10());
            (y.0, 10f64.powf(lo + (hi - lo) / keep))
        }
    }
}

fn draw_legend(img: &mut RgbImage, rect: &Rect, series: &[Series]) {
    rect.fill(img, BACKGROUND, LEGEND_OPACITY);
    rect.outline(img, 1, LEGEND_EDGE);
    let (_, row_h) = text::size("Ag", LEGEND);
    let mut y = rect.top + LEGEND_MARGIN / 2 + 1;
    for s in series.iter().filter(|s| !s.name.is_empty()) {
        let (x, cy) = (rect.left + LEGEND_MARGIN, (y + row_h / 2) as f64);
        draw::stroke(
            img,
            x as f64,
            cy,
            (x + SWATCH) as f64,
            cy,
            LINE_WIDTH,
            s.color,
        );
        let centre = x as f64 + SWATCH as f64 / 2.0;
        draw::marker(img, centre, cy, MARKER_RADIUS, s.marker, s.color);
        text::draw(img, x + SWATCH + 6, y, s.name, LEGEND, INK);
        y += row_h + 2;
    }
}

/// A line plot of one or more series with markers and a legend; the axes cover all finite
/// points (on a log axis, the positive ones).
pub fn lines(chart: &Chart, series: &[Series]) -> RgbImage {
    lines_with_layout(chart, series).0
}

/// [`lines`], and where it put the plot area, the legend and the point labels.
pub fn lines_with_layout(chart: &Chart, series: &[Series]) -> (RgbImage, LinesLayout) {
    let scale = chart.y_scale;
    let Some(((x0, mut x1), (y0, y1))) = data_range(series, scale) else {
        let img = no_data(chart);
        let layout = LinesLayout {
            plot_area: Rect::new(0, 0, img.width() as i64 - 1, img.height() as i64 - 1),
            legend: None,
            point_labels: Vec::new(),
        };
        return (img, layout);
    };
    if x1 == x0 {
        x1 = x0 + 1.0;
    }
    // Room for the markers and labels of the first and last points inside the plot area.
    let x_pad = 0.03 * (x1 - x0);
    let (x0, x1) = (x0 - x_pad, x1 + x_pad);
    let y = match scale {
        Scale::Linear => {
            let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { 1.0 };
            (y0 - pad, y1 + pad)
        }
        Scale::Log => {
            let ratio = if y1 > y0 { (y1 / y0).powf(0.05) } else { 2.0 };
            (y0 / ratio, y1 * ratio)
        }
    };
    let (mut f, mut yt) = frame(chart, (x0, x1), y, scale, &Ticks::Both, None);
    let mut legend = legend_rect(&f, series);
    if let Some((rect, hidden)) = legend {
        if hidden > 0 {
            let fraction = (rect.height() + 2 * LEGEND_MARGIN) as f64 / f.area.height() as f64;
            let raised = headroom(y, scale, fraction);
            (f, yt) = frame(chart, (x0, x1), raised, scale, &Ticks::Both, None);
            legend = legend_rect(&f, series);
        }
    }
    let legend = legend.map(|(rect, _)| rect);
    let mut img = draw_axes(chart, &f, &yt, &Ticks::Both);
    for s in series {
        for w in s.points.windows(2) {
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            draw::stroke(
                &mut img,
                f.px(ax),
                f.py(ay),
                f.px(bx),
                f.py(by),
                LINE_WIDTH,
                s.color,
            );
        }
        for (&(x, _), &(low, high)) in s.points.iter().zip(s.bars) {
            let px = f.px(x);
            let bottom = f.py(low);
            // A bar down to zero on a log axis reaches the bottom of the plot.
            let bottom = if bottom.is_finite() {
                bottom
            } else {
                f.area.bottom as f64
            };
            let top = f.py(high);
            if [px, top, bottom].iter().all(|v| v.is_finite()) && low.is_finite() {
                draw::line(&mut img, px, top, px, bottom, s.color);
                draw::line(&mut img, px - 3.0, top, px + 3.0, top, s.color);
                draw::line(&mut img, px - 3.0, bottom, px + 3.0, bottom, s.color);
            }
        }
        for i in marked(s.points.len()) {
            let (x, y) = s.points[i];
            draw::marker(&mut img, f.px(x), f.py(y), MARKER_RADIUS, s.marker, s.color);
        }
    }
    let mut placer = LabelPlacer::new(f.area.grown(-1));
    if let Some(rect) = legend {
        placer.block(rect);
    }
    let on_plot = |x: f64, y: f64| {
        let (px, py) = (f.px(x), f.py(y));
        (px.is_finite() && py.is_finite()).then(|| (px.round() as i64, py.round() as i64))
    };
    let r = MARKER_RADIUS as i64 + 1;
    for s in series {
        for &(x, y) in s.points {
            if let Some((px, py)) = on_plot(x, y) {
                placer.block(Rect::new(px - r, py - r, px + r, py + r));
            }
        }
    }
    let mut point_labels = Vec::new();
    let colors = LabelColors {
        text: INK,
        background: BACKGROUND,
        opacity: 0.85,
    };
    for s in series {
        for (&(x, y), label) in s.points.iter().zip(s.labels) {
            let Some((px, py)) = on_plot(x, y) else {
                continue;
            };
            let (w, h) = text::label_size(label, POINT_LABEL);
            let gap = r + 1;
            let rect = placer.place(
                (w, h),
                &[
                    (px + gap, py - h / 2),
                    (px - gap - w, py - h / 2),
                    (px - w / 2, py - gap - h),
                    (px - w / 2, py + gap),
                ],
            );
            text::label(&mut img, rect.left, rect.top, label, POINT_LABEL, colors);
            point_labels.push(rect);
        }
    }
    frame_lines(&mut img, &f);
    if let Some(rect) = &legend {
        draw_legend(&mut img, rect, series);
    }
    let layout = LinesLayout {
        plot_area: f.area,
        legend,
        point_labels,
    };
    (img, layout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_are_round_and_inside() {
        assert_eq!(
            nice_ticks(0.0, 100.0, 5),
            vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
        );
        assert_eq!(
            nice_ticks(0.3, 1.0, 4),
            vec![0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert!(nice_ticks(0.0, f64::NAN, 5).is_empty());
        assert_eq!(tick_text(0.6000000000000001, 0.2), "0.6");
        assert_eq!(tick_text(-0.0001, 0.5), "0.0");
    }

    #[test]
    fn log_ticks_step_by_decades() {
        assert_eq!(log_ticks(0.3, 30.0), vec![0.5, 1.0, 2.0, 5.0, 10.0, 20.0]);
        assert_eq!(log_ticks(0.05, 5000.0), vec![0.1, 1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(
            log_ticks(3.0, 4.0),
            vec![3.0, 3.5, 4.0],
            "a narrow range falls back to linear ticks"
        );
        assert!(log_ticks(0.0, 10.0).is_empty());
        assert_eq!(tick_text(0.2, 0.2), "0.2");
        assert_eq!(tick_text(20.0, 20.0), "20");
    }

    fn bar_pixels(img: &RgbImage) -> usize {
        img.pixels().filter(|p| **p == BAR).count()
    }

    #[test]
    fn histogram_bar_areas_follow_the_counts() {
        let chart = Chart::new("t", "x", "y");
        let one = histogram(&chart, &[0.0, 1.0, 2.0], &[10.0, 0.0]);
        let two = histogram(&chart, &[0.0, 1.0, 2.0], &[10.0, 5.0]);
        let (a, b) = (bar_pixels(&one), bar_pixels(&two));
        assert!(a > 1000, "{a}");
        let ratio = (b - a) as f64 / a as f64;
        assert!((ratio - 0.5).abs() < 0.05, "{ratio}");
        // Bad input is a chart that says so, not a panic.
        assert_eq!(bar_pixels(&histogram(&chart, &[0.0, 1.0], &[f64::NAN])), 0);
        assert_eq!(bar_pixels(&histogram(&chart, &[1.0, 0.0], &[1.0])), 0);
    }

    #[test]
    fn bars_and_lines_draw_their_data() {
        let chart = Chart::new("counts", "n", "");
        let img = bars(&chart, &["Car", "Person_sitting"], &[100.0, 0.0]);
        assert!(bar_pixels(&img) > 500);
        let red = Rgb([220, 0, 0]);
        let pts = [(0.0, 0.0), (1.0, 1.0), (f64::NAN, 3.0), (3.0, 0.5)];
        let img = lines(&chart, &[Series::new("loss", &pts, red, Marker::Circle)]);
        let red_pixels = |img: &RgbImage| img.pixels().filter(|p| **p == red).count();
        assert!(red_pixels(&img) > 200);
        // A bar from 0 to 2 at the middle point spans the plot's height (one at an end would
        // lie under the frame).
        let point = |bars: &[(f64, f64)]| {
            red_pixels(&lines(
                &chart,
                &[Series {
                    bars,
                    ..Series::new("", &[(1.0, 1.0), (2.0, 1.0), (3.0, 1.0)], red, Marker::Plus)
                }],
            ))
        };
        let no_bar = (f64::NAN, f64::NAN);
        let (bare, barred) = (point(&[]), point(&[no_bar, (0.0, 2.0)]));
        assert!(barred > bare + 250, "{barred} {bare}");
        assert_eq!(point(&[no_bar, (f64::NAN, 2.0)]), bare);
        assert_eq!(lines(&chart, &[]).dimensions(), (640, 400));
    }

    #[test]
    fn legend_box_hides_the_lines_behind_it() {
        let red = Rgb([220, 0, 0]);
        let mut img = RgbImage::from_pixel(300, 120, BACKGROUND);
        for y in (0..120).step_by(3) {
            draw::stroke(
                &mut img,
                0.0,
                y as f64,
                299.0,
                y as f64 + 20.0,
                LINE_WIDTH,
                red,
            );
        }
        let rect = Rect::new(20, 20, 260, 80);
        let series = [Series::new("a name", &[], Rgb([0, 0, 200]), Marker::Circle)];
        draw_legend(&mut img, &rect, &series);
        let text_column = (rect.left + LEGEND_MARGIN + SWATCH + 2)..rect.right;
        let reddest = text_column
            .flat_map(|x| (rect.top + 1..rect.bottom).map(move |y| (x, y)))
            .map(|(x, y)| img.get_pixel(x as u32, y as u32).0)
            .map(|[r, g, _]| r as i32 - g as i32)
            .max()
            .expect("a box");
        assert!(reddest < 20, "lines show through the legend: {reddest}");
    }

    #[test]
    fn log_axis_leaves_out_what_it_cannot_show_and_spreads_small_values() {
        let red = Rgb([220, 0, 0]);
        let blue = Rgb([0, 0, 220]);
        let small = [(1.0, 0.5), (2.0, 0.7), (3.0, 1.0)];
        let large = [(1.0, 50.0), (2.0, 200.0), (3.0, 0.0)];
        let chart = |y_scale| Chart {
            y_scale,
            ..Chart::new("t", "x (m)", "y (m)")
        };
        let rows = |img: &RgbImage, color: Rgb<u8>| {
            let ys: Vec<u32> = img
                .enumerate_pixels()
                .filter(|(_, _, p)| **p == color)
                .map(|(_, y, _)| y)
                .collect();
            ys.iter().max().unwrap_or(&0) - ys.iter().min().unwrap_or(&0)
        };
        let series = [
            Series::new("", &small, red, Marker::Circle),
            Series::new("", &large, blue, Marker::Square),
        ];
        let linear = lines(&chart(Scale::Linear), &series);
        let log = lines(&chart(Scale::Log), &series);
        assert!(rows(&linear, red) < 15, "flat on a linear axis");
        assert!(rows(&log, red) > 25, "spread out on a log axis");
    }
}
