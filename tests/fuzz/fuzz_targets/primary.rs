//! Fuzz target: primary/secondary interface packages (robot state and robot messages), split
//! off a stream the way the daemon reads them. An accepted package must encode again.
#![no_main]

use cellguard::protocol::primary::Package;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut rest = data;
    while let Ok(Some((package, used))) = Package::decode(rest) {
        assert!(used > 0 && used <= rest.len());
        rest = &rest[used..];
        let mut out = Vec::new();
        package.encode(&mut out);
        assert!(
            Package::decode(&out).is_ok(),
            "re-encoded package does not decode"
        );
    }
});
