//! The integration tests, one module per file, built as one binary: separate binaries
//! would each link the framework, the models and their dependencies again. `no_alloc` stays
//! a binary of its own, since its counting global allocator must see only its own test.

mod ahrs;
mod autodiff;
mod backend_kernels;
mod backends;
mod bad_input;
mod checkpoints;
mod common;
mod config_round_trip;
mod cuts;
mod examples;
mod fixed_lag;
mod imm;
mod ins_model;
mod iterated;
mod iterated_smoother;
mod linear_kf;
mod montecarlo;
mod pad;
mod particle;
mod rd08;
mod rd08_figures;
mod rd08_montecarlo;
mod rd08_threads;
mod robustness;
mod run;
mod srukf;
mod two_codes_agree;
