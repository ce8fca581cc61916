//! End-to-end, deterministic tests of the whole stack live in `tests/tests/`;
//! this library only helps them find the shipped scenes.

use std::path::PathBuf;

/// A scene shipped in the repository's `scenes/` folder.
pub fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes").join(name)
}
