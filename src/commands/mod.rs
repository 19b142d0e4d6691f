//! The subcommands' edges: each turns parsed arguments into calls on the pure core and
//! prints or writes the result.

pub mod model;
pub mod openloop;
