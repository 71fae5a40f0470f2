//! Simple charts as images: histograms, horizontal bar charts and line plots with axes, tick
//! labels and a title, drawn with [`crate::draw`]. Enough for a person to check a distribution
//! or a training curve; save with [`RgbImage::save`].

use image::{Rgb, RgbImage};

use crate::draw;

/// What every chart has: its size, its title and its axis names.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Drawn centred above the plot area.
    pub title: String,
    /// Drawn under the x axis.
    pub x_label: String,
    /// Drawn above the y axis.
    pub y_label: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Chart {
    /// A 640x400 chart.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Chart {
        Chart {
            title: title.to_string(),
            x_label: x_label.to_string(),
            y_label: y_label.to_string(),
            width: 640,
            height: 400,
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
    /// Line colour.
    pub color: Rgb<u8>,
    /// `(low, high)` ends of a vertical bar at each point, e.g. quartiles (empty: none).
    pub bars: &'a [(f64, f64)],
}

const BACKGROUND: Rgb<u8> = Rgb([255, 255, 255]);
const INK: Rgb<u8> = Rgb([30, 30, 30]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);
/// The fill of histogram and bar-chart bars.
pub const BAR: Rgb<u8> = Rgb([70, 120, 190]);
const TEXT_SCALE: i64 = 1;
const TITLE_SCALE: i64 = 2;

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

/// Formats a tick value with as many decimals as the tick spacing needs.
fn tick_text(value: f64, step: f64) -> String {
    let decimals = if step > 0.0 && step < 1.0 {
        (-step.log10().floor()) as usize
    } else {
        0
    };
    let s = format!("{value:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// The plot area of a chart and the mapping of data values into it.
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    left: i64,
    right: i64,
    top: i64,
    bottom: i64,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        self.left as f64 + (x - self.x0) / (self.x1 - self.x0) * (self.right - self.left) as f64
    }

    fn py(&self, y: f64) -> f64 {
        self.bottom as f64 - (y - self.y0) / (self.y1 - self.y0) * (self.bottom - self.top) as f64
    }
}

fn text_centred(img: &mut RgbImage, cx: i64, y: i64, s: &str, scale: i64) {
    let (w, _) = draw::text_size(s, scale);
    draw::text(img, cx - w / 2, y, s, scale, INK);
}

/// Which axes get numeric ticks; the other is left to the caller (category names).
#[derive(PartialEq)]
enum Ticks {
    Both,
    XOnly,
    None,
}

/// Draws the background, title, axis names, grid and ticks.
fn axes(chart: &Chart, x: (f64, f64), y: (f64, f64), ticks: Ticks, left: i64) -> (RgbImage, Frame) {
    let mut img = RgbImage::from_pixel(chart.width.max(64), chart.height.max(64), BACKGROUND);
    let (w, h) = (img.width() as i64, img.height() as i64);
    let f = Frame {
        x0: x.0,
        x1: x.1,
        y0: y.0,
        y1: y.1,
        left,
        right: w - 20,
        top: 44,
        bottom: h - 36,
    };
    text_centred(&mut img, w / 2, 8, &chart.title, TITLE_SCALE);
    draw::text(&mut img, 6, f.top - 14, &chart.y_label, TEXT_SCALE, INK);
    text_centred(
        &mut img,
        (f.left + f.right) / 2,
        h - 12,
        &chart.x_label,
        TEXT_SCALE,
    );
    let yt = if ticks == Ticks::Both {
        nice_ticks(y.0, y.1, 6)
    } else {
        Vec::new()
    };
    let ystep = if yt.len() > 1 { yt[1] - yt[0] } else { 1.0 };
    for &t in &yt {
        let py = f.py(t).round() as i64;
        draw::fill_rect(&mut img, f.left, py, f.right, py, GRID, 1.0);
        let s = tick_text(t, ystep);
        let (tw, th) = draw::text_size(&s, TEXT_SCALE);
        draw::text(&mut img, f.left - 6 - tw, py - th / 2, &s, TEXT_SCALE, INK);
    }
    if ticks != Ticks::None {
        let xt = nice_ticks(x.0, x.1, 8);
        let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
        for &t in &xt {
            let px = f.px(t).round() as i64;
            draw::fill_rect(&mut img, px, f.bottom, px, f.bottom + 4, INK, 1.0);
            text_centred(&mut img, px, f.bottom + 7, &tick_text(t, xstep), TEXT_SCALE);
        }
    }
    (img, f)
}

fn frame_lines(img: &mut RgbImage, f: &Frame) {
    draw::fill_rect(img, f.left, f.top, f.left, f.bottom, INK, 1.0);
    draw::fill_rect(img, f.left, f.bottom, f.right, f.bottom, INK, 1.0);
}

fn no_data(chart: &Chart) -> RgbImage {
    let (mut img, f) = axes(chart, (0.0, 1.0), (0.0, 1.0), Ticks::None, 60);
    frame_lines(&mut img, &f);
    text_centred(
        &mut img,
        (f.left + f.right) / 2,
        (f.top + f.bottom) / 2,
        "no data",
        2,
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
        Ticks::Both,
        60,
    );
    for (i, &c) in counts.iter().enumerate() {
        let (a, b) = (
            f.px(edges[i]).round() as i64,
            f.px(edges[i + 1]).round() as i64,
        );
        let y = f.py(c).round() as i64;
        if c > 0.0 {
            draw::fill_rect(&mut img, a + 1, y, b - 1, f.bottom, BAR, 1.0);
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
        .map(|n| draw::text_size(n, TEXT_SCALE).0)
        .max()
        .unwrap_or(0);
    let left = (name_width + 12).min(chart.width as i64 / 2);
    let most = values.iter().cloned().fold(0.0, f64::max).max(1.0);
    // Room on the right for the value written after the longest bar.
    let (mut img, f) = axes(chart, (0.0, most * 1.2), (0.0, 1.0), Ticks::XOnly, left);
    let slot = (f.bottom - f.top) as f64 / names.len() as f64;
    for (i, (name, &v)) in names.iter().zip(values).enumerate() {
        let y0 = (f.top as f64 + i as f64 * slot + 0.15 * slot).round() as i64;
        let y1 = (f.top as f64 + (i + 1) as f64 * slot - 0.15 * slot).round() as i64;
        let x1 = f.px(v).round() as i64;
        if v > 0.0 {
            draw::fill_rect(&mut img, f.left + 1, y0, x1, y1.max(y0), BAR, 1.0);
        }
        let (nw, th) = draw::text_size(name, TEXT_SCALE);
        let cy = (y0 + y1) / 2 - th / 2;
        draw::text(&mut img, f.left - 6 - nw, cy, name, TEXT_SCALE, INK);
        let value = if v.fract() == 0.0 {
            format!("{v}")
        } else {
            format!("{v:.3}")
        };
        draw::text(&mut img, x1 + 4, cy, &value, TEXT_SCALE, INK);
    }
    frame_lines(&mut img, &f);
    img
}

/// A line plot of one or more series with a legend; the axes cover all finite points.
pub fn lines(chart: &Chart, series: &[Series]) -> RgbImage {
    let finite = || {
        series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in finite() {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    for s in series {
        for &(low, high) in s.bars.iter().filter(|b| b.0.is_finite() && b.1.is_finite()) {
            y0 = y0.min(low);
            y1 = y1.max(high);
        }
    }
    if x0 > x1 {
        return no_data(chart);
    }
    if x1 == x0 {
        x1 = x0 + 1.0;
    }
    let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { 1.0 };
    let (mut img, f) = axes(chart, (x0, x1), (y0 - pad, y1 + pad), Ticks::Both, 60);
    for s in series {
        for w in s.points.windows(2) {
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            if [ax, ay, bx, by].iter().all(|v| v.is_finite()) {
                draw::line(&mut img, f.px(ax), f.py(ay), f.px(bx), f.py(by), s.color);
            }
        }
        for (&(x, _), &(low, high)) in s.points.iter().zip(s.bars) {
            if [x, low, high].iter().all(|v| v.is_finite()) {
                let (px, top, bottom) = (f.px(x), f.py(high), f.py(low));
                draw::line(&mut img, px, top, px, bottom, s.color);
                draw::line(&mut img, px - 3.0, top, px + 3.0, top, s.color);
                draw::line(&mut img, px - 3.0, bottom, px + 3.0, bottom, s.color);
            }
        }
        if let [(x, y)] = s.points {
            if x.is_finite() && y.is_finite() {
                let (px, py) = (f.px(*x).round() as i64, f.py(*y).round() as i64);
                draw::fill_rect(&mut img, px - 1, py - 1, px + 1, py + 1, s.color, 1.0);
            }
        }
    }
    let mut ly = f.top + 4;
    for s in series {
        let (tw, th) = draw::text_size(s.name, TEXT_SCALE);
        let lx = f.right - tw - 24;
        draw::fill_rect(
            &mut img,
            lx,
            ly + th / 2,
            lx + 12,
            ly + th / 2 + 1,
            s.color,
            1.0,
        );
        draw::text(&mut img, lx + 16, ly, s.name, TEXT_SCALE, INK);
        ly += th + 4;
    }
    frame_lines(&mut img, &f);
    img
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
        let img = lines(
            &chart,
            &[Series {
                name: "loss",
                points: &pts,
                color: red,
                bars: &[],
            }],
        );
        let red_pixels = |img: &RgbImage| img.pixels().filter(|p| **p == red).count();
        assert!(red_pixels(&img) > 200);
        // A bar from 0 to 2 at the middle point spans the plot's height (one at an end would
        // lie under the frame).
        let point = |bars: &[(f64, f64)]| {
            red_pixels(&lines(
                &chart,
                &[Series {
                    name: "p",
                    points: &[(1.0, 1.0), (2.0, 1.0), (3.0, 1.0)],
                    color: red,
                    bars,
                }],
            ))
        };
        let no_bar = (f64::NAN, f64::NAN);
        let (bare, barred) = (point(&[]), point(&[no_bar, (0.0, 2.0)]));
        assert!(barred > bare + 250, "{barred} {bare}");
        assert_eq!(point(&[no_bar, (f64::NAN, 2.0)]), bare);
        assert_eq!(lines(&chart, &[]).dimensions(), (640, 400));
    }
}
