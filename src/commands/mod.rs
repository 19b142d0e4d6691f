//! The subcommands' edges: each turns parsed arguments into calls on the pure core and
//! prints or writes the result.

pub mod emulate;
pub mod model;
pub mod ports;
