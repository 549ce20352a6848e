//! The plate validation fails when a dataset asks more than a law delivers, and passes on the
//! data as shipped.

use std::path::Path;

use xtask::{plates, workspace_root};

const FE: &str = "validation/data/rubber_sphere_plates_fe_nu046.csv";

fn copy_with(dir: &Path, text: &str) {
    std::fs::write(dir.join("rubber_sphere_plates_fe_nu046.csv"), text).unwrap();
}

#[test]
fn shipped_fe_data_passes() {
    let r = plates::validate(&workspace_root().join("validation/data"), true, None).unwrap();
    assert!(r.failures.is_empty(), "{:#?}", r.failures);
    assert!(
        r.rows
            .iter()
            .any(|r| r.law == "nonlocal" && r.dataset.starts_with("rubber"))
    );
    assert!(r.interpolation_check < 1e-3, "{}", r.interpolation_check);
}

#[test]
fn tightened_nonlocal_tolerance_fails_naming_file_law_and_errors() {
    let text = std::fs::read_to_string(workspace_root().join(FE)).unwrap();
    let tight = text.replace(
        "law=nonlocal max_rel_force_error=0.02",
        "law=nonlocal max_rel_force_error=1e-6",
    );
    assert_ne!(
        tight, text,
        "the tolerance line of the shipped file changed"
    );
    let dir = tempfile::tempdir().unwrap();
    copy_with(dir.path(), &tight);
    let r = plates::validate(dir.path(), false, None).unwrap();
    assert_eq!(r.failures.len(), 1, "{:#?}", r.failures);
    let msg = &r.failures[0];
    assert!(msg.contains("rubber_sphere_plates_fe_nu046.csv"), "{msg}");
    assert!(msg.contains("law `nonlocal`"), "{msg}");
    assert!(msg.contains("exceeds the allowed 1e-6"), "{msg}");
    let row = r
        .rows
        .iter()
        .find(|r| r.law == "nonlocal")
        .expect("a nonlocal row");
    assert!(row.failed && row.max_rel > 1e-6);

    // The untouched copy in the same place passes.
    copy_with(dir.path(), &text);
    let r = plates::validate(dir.path(), false, None).unwrap();
    assert!(r.failures.is_empty(), "{:#?}", r.failures);
}

#[test]
fn malformed_tolerance_line_is_an_error_with_file_and_line() {
    let text = std::fs::read_to_string(workspace_root().join(FE)).unwrap();
    let bad = text.replace("range_d_over_r=0.005..0.25", "range_d_over_r=0.25..0.005");
    let dir = tempfile::tempdir().unwrap();
    copy_with(dir.path(), &bad);
    let e = plates::validate(dir.path(), false, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("rubber_sphere_plates_fe_nu046.csv:9: field `tolerance`: range_d_over_r"),
        "{e}"
    );
}
