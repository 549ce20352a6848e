//! `cargo xtask test` builds the xtask binary, then the whole suite, in one profile. Every
//! dependency the two share must have the same features in both, or cargo builds it (and
//! everything above it: rayon, faer, parry3d) twice. The dev-dependencies switch features on
//! that the binary's own graph lacks; xtask's Cargo.toml names them.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use xtask::workspace_root;

/// Each package (name and version) of `cargo tree` with `args`, and the feature sets it is
/// built with (two where a build script or macro needs it with others).
fn features(args: &[&str]) -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(workspace_root())
        .args(["tree", "--locked", "--prefix", "none", "-f", "{p}|{f}"])
        .args(args)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut map = BTreeMap::<String, BTreeSet<String>>::new();
    for line in String::from_utf8(out.stdout)
        .expect("cargo tree prints UTF-8")
        .lines()
    {
        let Some((package, features)) = line.split_once('|') else {
            continue;
        };
        // "name vX.Y.Z (path)" for workspace members: name and version are enough.
        let mut words = package.split_whitespace();
        let (Some(name), Some(version)) = (words.next(), words.next()) else {
            continue;
        };
        let features = features.trim_end_matches(" (*)").to_string();
        map.entry(format!("{name} {version}"))
            .or_default()
            .insert(features);
    }
    map
}

#[test]
fn the_xtask_binary_and_the_suite_build_their_shared_dependencies_alike() {
    let binary = features(&["-p", "xtask", "-e", "normal,build"]);
    let suite = features(&["--workspace", "-e", "normal,build,dev"]);
    assert!(binary.keys().any(|k| k.starts_with("faer ")), "{binary:?}");
    let differ: Vec<String> = binary
        .iter()
        .filter_map(|(id, f)| {
            let g = suite.get(id)?;
            (f != g).then(|| format!("{id}: {f:?} for the binary, {g:?} for the suite"))
        })
        .collect();
    assert!(
        differ.is_empty(),
        "built twice by `cargo xtask test`; name the suite's features in xtask/Cargo.toml:\n{}",
        differ.join("\n")
    );
}
