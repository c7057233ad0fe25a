//! The examples' printed claims: each example is compiled in here as a module, so that
//! its own `#[cfg(test)]` tests run with the integration tests, on the very code that
//! prints the claims.

// The example's `main` is not called here.
#[allow(dead_code)]
#[path = "../examples/custom_model.rs"]
mod custom_model;
