//! The subcommands' edges: each turns parsed arguments into calls on the pure core and
//! prints or writes the result.

pub mod attach;
pub mod compare;
pub mod conform;
pub mod emulate;
pub mod export;
pub mod identify;
pub mod ls;
pub mod model;
pub mod openloop;
pub mod outputs;
pub mod ports;
pub mod profile;
pub mod replay;
pub mod report;
pub mod rerun;
pub mod run;
pub mod stop;
pub mod sweep;
