//! Fixtures shared by the integration tests' modules: the RD-08 flights and sensor logs,
//! simulated once per test binary whichever module asks first ([`rd08`]).
//!
//! Only what is really the same in two or more modules lives here; a fixture that differs
//! between modules on purpose (another noise, another size) is parameterised or stays in
//! its module, with the reason beside it.

pub mod rd08;
