//! `capmesh` as people run it, one module per feature, in one test binary: [`offline`]
//! (`match`, `cases`, bad input), [`simulations`] (`sim`, `experiment`, `bench` in one
//! process), [`processes`] (`world`, robots as processes, `inject --site`, `alive`), [`lab`]
//! (`deploy/lab.sh`, the shipped zenoh files) and [`fleet`] (`fleet`, `provision`); what
//! they share is in [`support`].

mod fleet;
mod lab;
mod offline;
mod processes;
mod simulations;
mod support;
