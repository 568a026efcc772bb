//! Line plots with mean ± std bands (learning curves, the critic analysis),
//! drawn once and written as PNG and SVG.
//!
//! PNG text needs a font and the workspace has no system fonts (no
//! fontconfig): DejaVu Sans, embedded by the `dejavu` crate (MIT/Apache-2.0
//! crate; the fonts under the Bitstream Vera / DejaVu licence, free to embed
//! and redistribute), is registered with plotters' `ab_glyph` backend as
//! `sans-serif` on first use. SVG text is left to the viewer's fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Context, Result, anyhow};
use equirl_agents::io::write_atomic;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// Pixel size of every figure.
pub const SIZE: (u32, u32) = (900, 560);

/// One line of a figure, with its ± band.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Legend entry.
    pub label: String,
    /// Abscissae, increasing.
    pub x: Vec<f64>,
    /// Line.
    pub mean: Vec<f64>,
    /// Half-width of the band around the line (0: no band).
    pub std: Vec<f64>,
}

/// A figure: title, axis labels and its lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Caption above the plot.
    pub title: String,
    /// Horizontal axis label.
    pub x_label: String,
    /// Vertical axis label.
    pub y_label: String,
    /// Lines, drawn in order with distinct colours.
    pub bands: Vec<Band>,
    /// Values the vertical axis spans whatever the data (e.g. `[0, 1]` for
    /// returns, so figures compare and flat lines stay readable).
    pub y_include: Vec<f64>,
}

fn register_fonts() {
    static FONTS: Once = Once::new();
    FONTS.call_once(|| {
        // The bytes are a valid TrueType font shipped by the crate; a failure
        // would only mean text-less PNGs, which a test would catch.
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// The data ranges of a figure, padded so lines do not sit on the frame.
fn ranges(fig: &Figure) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for b in &fig.bands {
        for (i, &xi) in b.x.iter().enumerate() {
            let (m, s) = (b.mean[i], b.std.get(i).copied().unwrap_or(0.0));
            if !(xi.is_finite() && m.is_finite()) {
                continue;
            }
            x = (x.0.min(xi), x.1.max(xi));
            y = (y.0.min(m - s), y.1.max(m + s));
        }
    }
    for &v in &fig.y_include {
        y = (y.0.min(v), y.1.max(v));
    }
    if !x.0.is_finite() {
        return (0.0..1.0, 0.0..1.0);
    }
    let pad = |(lo, hi): (f64, f64), frac: f64| {
        let span = (hi - lo).abs().max(1e-9 * hi.abs().max(1.0));
        let span = if hi > lo { span } else { 1.0 };
        (lo - frac * span)..(hi + frac * span)
    };
    (pad(x, 0.02), pad(y, 0.08))
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing the figure: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (xr, yr) = ranges(fig);
    let mut chart = ChartBuilder::on(root)
        .caption(&fig.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(xr, yr)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(&fig.x_label)
        .y_desc(&fig.y_label)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    for (i, band) in fig.bands.iter().enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let points = || band.x.iter().zip(&band.mean).map(|(&x, &y)| (x, y));
        if band.std.iter().any(|&s| s > 0.0) {
            let upper = band
                .x
                .iter()
                .zip(band.mean.iter().zip(&band.std))
                .map(|(&x, (&m, &s))| (x, m + s));
            let lower = band
                .x
                .iter()
                .zip(band.mean.iter().zip(&band.std))
                .map(|(&x, (&m, &s))| (x, m - s))
                .rev();
            let outline: Vec<(f64, f64)> = upper.chain(lower).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    colour.mix(0.18).filled(),
                )))
                .map_err(err)?;
        }
        let style = ShapeStyle::from(colour).stroke_width(2);
        chart
            .draw_series(LineSeries::new(points(), style))
            .map_err(err)?
            .label(band.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        if band.x.len() == 1 {
            chart
                .draw_series(points().map(|p| Circle::new(p, 4, colour.filled())))
                .map_err(err)?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The figure as PNG bytes.
pub fn render_png(fig: &Figure) -> Result<Vec<u8>> {
    register_fonts();
    let (w, h) = SIZE;
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw(&root, fig)?;
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().context("encoding the PNG header")?;
    writer
        .write_image_data(&rgb)
        .context("encoding the PNG image")?;
    writer.finish().context("finishing the PNG")?;
    Ok(out)
}

/// The figure as an SVG document.
pub fn render_svg(fig: &Figure) -> Result<String> {
    register_fonts();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        draw(&root, fig)?;
    }
    Ok(svg)
}

/// Writes `STEM.png` and `STEM.svg` atomically; returns their paths.
pub fn write_figure(fig: &Figure, stem: &Path) -> Result<(PathBuf, PathBuf)> {
    if let Some(dir) = stem.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let with = |ext: &str| {
        let mut name = stem.as_os_str().to_os_string();
        name.push(ext);
        PathBuf::from(name)
    };
    let (png, svg) = (with(".png"), with(".svg"));
    write_atomic(&png, &render_png(fig)?)?;
    write_atomic(&svg, render_svg(fig)?.as_bytes())?;
    Ok((png, svg))
}
