//! Where the real KITTI frames are, for every test that reads them
//! (included by path from other crates' tests): `../shared/realdata/mini-kitti`
//! beside the repository, 10 labelled scans of sequences 00 and 01 in
//! SemanticKITTI layout. KITTI is CC BY-NC-SA: the tests read it in place and
//! never copy it into the repository.

use std::path::PathBuf;

/// The real frames' dataset root, or None when the folder is absent (a
/// user's clone): the test then prints why and passes. In CI (`CI=true`) an
/// absent folder is a failure, so that the real-frame tests cannot go
/// missing unnoticed.
pub fn mini_kitti(test: &str) -> Option<PathBuf> {
    // Every crate is crates/NAME, so ../../.. from its manifest is the
    // folder that holds the repository (and shared/).
    let root =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/realdata/mini-kitti");
    if root.join("sequences").is_dir() {
        return Some(root);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{test}: the real KITTI frames must be present in CI: {} is missing",
        root.display()
    );
    println!("{test}: skipped: {} is not here", root.display());
    None
}
