//! The property-test runner every parser fuzz test uses (included by path
//! from other crates' tests): a fixed seed, printed, overridable with
//! `P2NET_PROPTEST_SEED` to explore, and no failure files written.

use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

pub const DEFAULT_SEED: u64 = 20261215;

pub fn runner(what: &str, cases: u32) -> TestRunner {
    let seed = std::env::var("P2NET_PROPTEST_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .unwrap_or(DEFAULT_SEED);
    println!("{what}: proptest seed {seed} (P2NET_PROPTEST_SEED), {cases} cases");
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &key))
}
