//! Fuzz target `filter_request`: the logic and the properties checked live in
//! `hycbf_testkit::fuzz::filter_request`, so that `tests/fuzz_corpus.rs` replays the corpus through the same
//! code on the stable toolchain.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    hycbf_testkit::fuzz::filter_request(data);
});
