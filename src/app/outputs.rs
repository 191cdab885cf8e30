//! Writing a command's results where the user asked: the folders are created, the JSON
//! goes first, and a plot that cannot be drawn once the work is done is a warning, so
//! no result is lost to a chart.

use crate::io::plot::LineChart;
use anyhow::Context;
use std::path::Path;

/// Creates the folder `path` goes in, if it names one.
pub fn create_parent(path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    Ok(())
}

/// Writes `value` as pretty JSON to `path`, creating its folder.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    create_parent(path)?;
    std::fs::write(path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Draws `chart` to `path` (creating its folder); on failure logs a warning naming
/// the file and returns false.
pub fn write_plot(chart: &LineChart, path: &Path) -> bool {
    let written = create_parent(path)
        .map_err(|e| format!("{e:#}"))
        .and_then(|()| chart.write_svg(path).map_err(|e| e.to_string()));
    match written {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!("plot {} not written: {e}", path.display());
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::plot::Series;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("active-pose-outputs-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn json_and_plots_create_their_folders() {
        let dir = scratch("folders");
        write_json(&dir.join("a/b/r.json"), &[1, 2]).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.join("a/b/r.json"))
                .unwrap()
                .trim(),
            "[\n  1,\n  2\n]"
        );
        let chart = LineChart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series::line("s", vec![(0.0, 1.0), (1.0, 2.0)])],
        };
        assert!(write_plot(&chart, &dir.join("c/p.svg")));
        assert!(dir.join("c/p.svg").is_file());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_plot_that_cannot_be_drawn_is_a_warning_not_an_error() {
        let dir = scratch("blocked");
        std::fs::create_dir_all(&dir).unwrap();
        // A file where the plot's folder should be.
        std::fs::write(dir.join("f"), "").unwrap();
        let chart = LineChart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series::line("s", vec![(0.0, 1.0), (1.0, 2.0)])],
        };
        assert!(!write_plot(&chart, &dir.join("f/p.svg")));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
