//! The example specs of `api/examples/`, embedded once in the library.
//!
//! Owns: the text of the adaptive-cruise-control example (`acc.json`, dry road then ice) and of the
//! extended Dubins car (`dubins.json`, dry then wet ground) and of the ring road (`ring.json`,
//! asphalt, gravel and ice round a loop), as the repository ships them. The demo,
//! the dashboard's example files and the tests read them from here. It must not change or
//! validate them: that is the spec module's work, on whatever text it is given.

/// The ACC example, `api/examples/acc.json`.
pub const ACC: &str = include_str!("../api/examples/acc.json");

/// The Dubins example, `api/examples/dubins.json`.
pub const DUBINS: &str = include_str!("../api/examples/dubins.json");

/// The ring road, `api/examples/ring.json`: three surfaces in a cycle, a reset on entering gravel.
pub const RING: &str = include_str!("../api/examples/ring.json");
