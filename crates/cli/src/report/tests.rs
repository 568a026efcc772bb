use std::path::Path;

use equirl_experiments::report::collect;
use equirl_experiments::testutil::{absent_temp_dir, paper_table_runs};

use super::*;

/// The PNG decodes to the figure size with more than two colours (text,
/// lines, bands), and the SVG is one well-formed `<svg>` element with text.
pub(crate) fn check_figures(png_path: &Path, svg_path: &Path) {
    let bytes = std::fs::read(png_path).unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), plot::SIZE);
    let mut colours = std::collections::BTreeSet::new();
    for px in buf[..info.buffer_size()].chunks(3) {
        colours.insert((px[0], px[1], px[2]));
        if colours.len() > 16 {
            break;
        }
    }
    assert!(colours.len() > 16, "a nearly blank PNG: {colours:?}");
    let svg = std::fs::read_to_string(svg_path).unwrap();
    let trimmed = svg.trim();
    assert!(
        trimmed.starts_with("<svg") && trimmed.ends_with("</svg>"),
        "{}",
        &svg[..svg.len().min(200)]
    );
    assert_eq!(trimmed.matches("<svg").count(), 1);
    assert!(svg.contains("<text"), "no text in the SVG");
    assert!(
        svg.contains("<polyline") || svg.contains("<path"),
        "no lines in the SVG"
    );
    assert_eq!(
        svg.matches("<text").count(),
        svg.matches("</text>").count(),
        "unbalanced text elements"
    );
}

/// The paper's tables of a folder of runs in all three formats, with bold
/// bests and incomplete seeds marked, and the curves as figures and files.
#[test]
fn a_folder_of_runs_gives_the_paper_tables() {
    let dir = absent_temp_dir("report-synthetic");
    paper_table_runs(&dir);
    let report = collect(&dir).unwrap();

    let md = markdown_table(&report, Metric::Best);
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(
        lines[0],
        "| Task | Num. Demos | Equi CQL | Non-Equi CQL | Equi IQL w/ Non-Equi Actor |"
    );
    assert_eq!(
        lines[2],
        "| Drawer-Opening | 1 | – | **0.5000 ± 0.0000 (1/3)** | – |"
    );
    assert_eq!(
        lines[3],
        "| Block-in-Bowl | 1 | **0.4000 ± 0.1633** | 0.3000 ± 0.1633 | 0.3500 ± 0.1633 |"
    );
    assert_eq!(
        lines[4],
        "|  | 10 | **0.7000 ± 0.1633** | 0.6000 ± 0.1633 | 0.6500 ± 0.1633 |"
    );
    let md_final = markdown_table(&report, Metric::Final);
    assert!(md_final.contains("| 0.2500 ± 0.1000 (2/3) |"), "{md_final}");

    let tex = latex(&report);
    assert!(
        tex.contains(
            "\\multirow{2}{*}{Block-in-Bowl} & 1 & \\textbf{0.4000\\scriptsize{$\\pm$0.1633}} & \
             0.3000\\scriptsize{$\\pm$0.1633} & 0.3500\\scriptsize{$\\pm$0.1633} \\\\"
        ),
        "{tex}"
    );
    assert!(
        tex.contains("\\textbf{Equi IQL w/ Non-Equi Actor}"),
        "{tex}"
    );
    assert_eq!(tex.matches("\\begin{table}").count(), 2);
    assert_eq!(tex.matches("\\begin{tabular}{ll|ccc}").count(), 2);

    let csv = csv(&report);
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 1 + 3 * 3);
    assert!(rows[0].starts_with("task,task_label,dataset,dataset_label,variant"));
    let abl_row = rows
        .iter()
        .find(|r| r.starts_with("block_in_bowl,Block-in-Bowl,expert-1,1,equi_iql_cnn_actor"))
        .unwrap();
    let fields: Vec<&str> = abl_row.split(',').collect();
    assert_eq!(&fields[6..9], ["3", "3", "2"]);
    assert_eq!(fields[11], "3");
    assert!((fields[12].parse::<f64>().unwrap() - 0.25).abs() < 1e-12);
    assert_eq!(fields[14], "2");

    // Curves: one figure per row, one band per variant, labelled with its seeds.
    let figs = curve_figures(&report);
    assert_eq!(figs.len(), 3);
    let (_, _, fig) = &figs[1];
    assert_eq!(fig.bands.len(), 3);
    let abl_band = &fig.bands[2];
    assert_eq!(abl_band.x, [1000.0, 2000.0]);
    assert!((abl_band.mean[1] - 0.25).abs() < 1e-12);
    assert!((abl_band.mean[0] - 0.30).abs() < 1e-12);
    assert!(abl_band.label.contains("(3 seeds)"));

    assert_eq!(
        runs_line(&report),
        "18 of 19 runs complete (19 started: 1 stale); updates per run: 2000; run wall time \
         0.01 h summed, 1 s the longest"
    );
    let out = dir.join("report");
    let files = write_report(&report, &out).unwrap();
    assert_eq!(files.curves.len(), 3);
    let md = std::fs::read_to_string(&files.markdown).unwrap();
    assert!(md.contains("## Final evaluation discounted return"));
    assert!(md.contains("curves/block_in_bowl__expert-10.png"));
    assert_eq!(std::fs::read_to_string(&files.csv).unwrap(), csv);
    for c in &files.curves {
        check_figures(&c.png, &c.svg);
    }
    // Reports written into the folder are not mistaken for runs next time.
    let again = collect(&dir).unwrap();
    assert_eq!(again.rows, report.rows);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn csv_fields_are_quoted() {
    assert_eq!(csv_field("a,b"), "\"a,b\"");
    assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
}
