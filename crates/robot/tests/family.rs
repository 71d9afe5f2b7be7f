//! Which family a checkpoint holds comes from its `config.json` alone, and a config that cannot
//! be read is an error naming the file — never a silent guess of π0.5.

use std::path::{Path, PathBuf};

use vla_robot::family_of;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

#[test]
fn each_fixture_is_claimed_by_its_family() {
    for (dir, family) in [
        (fixture("tiny_f32_1cam").join("checkpoint"), "π0.5"),
        (fixture("openpi_pipeline").join("checkpoint"), "π0.5"),
        (fixture("groot_tiny").join("isaac"), "GR00T N1.5"),
        (fixture("groot_tiny").join("lerobot"), "GR00T N1.5"),
    ] {
        let got = family_of(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        assert_eq!(got.name, family, "{}", dir.display());
    }
}

#[test]
fn a_missing_unreadable_or_invalid_config_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let message = |dir: &Path| match family_of(dir) {
        Ok(family) => panic!("{}: taken as {}", dir.display(), family.name),
        Err(e) => e.to_string(),
    };
    let e = message(dir.path());
    assert!(e.contains("config.json not found"), "{e}");

    std::fs::write(dir.path().join("config.json"), "{\"type\": \"pi05\",").unwrap();
    let e = message(dir.path());
    assert!(e.contains("config.json: invalid config"), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");

    std::fs::write(dir.path().join("config.json"), [0xff, 0xfe, 0x00]).unwrap();
    let e = message(dir.path());
    assert!(e.contains("config.json"), "{e}");

    let e = message(&dir.path().join("absent"));
    assert!(e.contains("checkpoint directory not found"), "{e}");
}
