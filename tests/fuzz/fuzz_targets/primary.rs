//! Fuzz target: primary/secondary interface packages (robot state and robot messages), split
//! off a stream the way the daemon reads them, in each robot-state layout (3.0, 3.2, 3.5+) in
//! turn, so the committed corpus stays valid. An accepted package must encode again in that
//! layout and decode; a raw master board sub-package goes through its own decoder too.
#![no_main]

use cellguard::protocol::primary::{
    Layout, MASTER_BOARD_DATA, MasterBoardData, Package, SubPackage,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for layout in Layout::ALL {
        let mut rest = data;
        while let Ok(Some((package, used))) = Package::decode_with(rest, layout) {
            assert!(used > 0 && used <= rest.len());
            rest = &rest[used..];
            if let Package::RobotState(subs) = &package {
                for sub in subs {
                    if let SubPackage::Unknown {
                        subtype: MASTER_BOARD_DATA,
                        data,
                    } = sub
                    {
                        let _ = MasterBoardData::decode(data, layout);
                    }
                }
            }
            let mut out = Vec::new();
            package.encode_with(layout, &mut out);
            assert!(
                Package::decode_with(&out, layout).is_ok(),
                "re-encoded package does not decode"
            );
        }
    }
});
