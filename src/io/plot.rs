//! SVG charts (plotters) for the figures the commands report.

use plotters::prelude::*;
use std::path::Path;

/// One named line of a chart.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// (x, y) points, drawn in order.
    pub points: Vec<(f64, f64)>,
    /// Join the points with a line (else markers only).
    pub lines: bool,
}

impl Series {
    /// A line through `points`.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            lines: true,
        }
    }

    /// Markers at `points`, no line.
    pub fn markers(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            lines: false,
        }
    }
}

/// A line chart: title, axis labels and the lines.
#[derive(Clone, Debug)]
pub struct LineChart {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

/// Writing a chart failed.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing finite to draw.
    #[error("chart `{0}` has no finite point")]
    Empty(String),
    /// The drawing backend failed (e.g. the file could not be written).
    #[error("writing chart {path}: {message}")]
    Draw {
        /// Output path.
        path: String,
        /// What the backend said.
        message: String,
    },
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(90, 90, 90),
];

impl LineChart {
    /// Writes the chart as an SVG file of 800 x 500 pixels.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        let finite = || {
            self.series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|p| p.0.is_finite() && p.1.is_finite())
        };
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            return Err(PlotError::Empty(self.title.clone()));
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let pad = ((y1 - y0) * 0.08).max(1e-9);
        let (y0, y1) = (
            (y0 - pad).max(if y0 >= 0.0 { 0.0 } else { f64::NEG_INFINITY }),
            y1 + pad,
        );
        let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| draw_err(&e))?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .draw()
            .map_err(|e| draw_err(&e))?;
        for (i, s) in self.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let radius = if s.lines { 3 } else { 5 };
            let dots = chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, radius, color.filled())))
                .map_err(|e| draw_err(&e))?;
            if s.lines {
                chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                    .map_err(|e| draw_err(&e))?
                    .label(&s.name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            } else {
                dots.label(&s.name)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| draw_err(&e))?;
        root.present().map_err(|e| draw_err(&e))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_an_svg_with_every_series_label() {
        let dir = std::env::temp_dir().join(format!("active-pose-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.svg");
        let chart = LineChart {
            title: "t".into(),
            x_label: "k".into(),
            y_label: "mm".into(),
            series: vec![
                Series::line("random", vec![(1.0, 3.0), (2.0, 2.0)]),
                Series::markers("sorted", vec![(1.0, 2.0), (2.0, f64::NAN)]),
            ],
        };
        chart.write_svg(&path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("random") && svg.contains("sorted"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn empty_chart_is_an_error() {
        let chart = LineChart {
            title: "e".into(),
            x_label: String::new(),
            y_label: String::new(),
            series: vec![],
        };
        assert!(matches!(
            chart.write_svg(Path::new("/nonexistent/x.svg")),
            Err(PlotError::Empty(_))
        ));
    }
}
