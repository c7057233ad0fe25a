//! The RD-08 case end to end: GPS fusion against the unaided INS, on the paper's scenario.

use crate::common::rd08::{case, default_case};
use fusekit_models::ins::position_error_ned;
use fusekit_models::rd08::{FilterRun, Scenario};
use nalgebra::Vector3;

#[test]
fn gps_fusion_beats_the_unaided_ins_and_bounds_altitude() {
    let scenario = Scenario::default();
    let case = default_case();
    let (fused_run, fused) = scenario.run(case, true).unwrap();
    let (ins_run, ins) = scenario.run(case, false).unwrap();

    // GPS fusion wins on position and velocity, per axis.
    for k in 0..3 {
        assert!(
            fused.position.rms[k] < ins.position.rms[k],
            "position axis {k}: {fused:?} vs {ins:?}"
        );
        assert!(
            fused.velocity.rms[k] < ins.velocity.rms[k],
            "velocity axis {k}"
        );
    }

    // The unaided altitude error keeps growing; the fused one stays bounded by the GPS.
    let sd_h = |run: &FilterRun, t: f64| {
        let k = run.estimates.iter().position(|e| e.t >= t).unwrap();
        run.estimates[k].p[(5, 5)].sqrt()
    };
    let windows: Vec<f64> = (0..5)
        .map(|i| {
            let v: Vec<f64> = ins_run
                .estimates
                .iter()
                .zip(&case.truth)
                .filter(|(e, _)| e.t >= 10.0 * i as f64 && e.t < 10.0 * (i + 1) as f64)
                .map(|(e, x)| (e.x[5] - x[5]).powi(2))
                .collect();
            (v.iter().sum::<f64>() / v.len() as f64).sqrt()
        })
        .collect();
    let (sd10, sd25, sd50) = (
        sd_h(&ins_run, 10.0),
        sd_h(&ins_run, 25.0),
        sd_h(&ins_run, 50.0),
    );
    println!(
        "unaided |δh| RMS per 10 s: {windows:?} m; its σ_h at 10/25/50 s: {sd10} {sd25} {sd50} m"
    );
    // The unaided filter's own σ_h grows without bound, and so does its realised error
    // envelope (whose sign wanders with the attitude error feeding it).
    assert!(
        sd10 < sd25 && sd25 < sd50,
        "unaided σ_h {sd10} {sd25} {sd50}"
    );
    let late = windows[2..].iter().cloned().fold(0.0, f64::max);
    assert!(
        late > 5.0 * windows[0],
        "unaided |δh| RMS per 10 s: {windows:?}"
    );
    // The fused σ_h shrinks to the GPS-limited level and stays there.
    assert!(sd_h(&fused_run, 50.0) < sd_h(&fused_run, 10.0));
    assert!(sd_h(&fused_run, 50.0) < sd50 / 100.0);
    let worst_fused_h = fused_run
        .estimates
        .iter()
        .zip(&case.truth)
        .map(|(e, x)| (e.x[5] - x[5]).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_fused_h < 20.0,
        "fused |δh| reached {worst_fused_h} m (σ_GPS,h = 20 m)"
    );
    assert!(
        worst_fused_h < late,
        "fused {worst_fused_h} m vs unaided {late} m"
    );

    // The fused horizontal position is better than the raw GPS fixes it eats.
    let mut gps_sq = 0.0;
    for fix in &case.log.gps {
        let k = case
            .flight
            .samples
            .iter()
            .position(|s| (s.t - fix.t).abs() < 1e-6)
            .unwrap();
        let s = &case.flight.samples[k];
        let e = position_error_ned(
            &Vector3::new(fix.lat, fix.lon, fix.h),
            &Vector3::new(s.lat, s.lon, s.h),
        );
        gps_sq += e[0] * e[0] + e[1] * e[1];
    }
    let gps_rms = (gps_sq / case.log.gps.len() as f64).sqrt();
    let fused_rms = (fused.position.rms[0].powi(2) + fused.position.rms[1].powi(2)).sqrt();
    assert!(
        fused_rms < gps_rms,
        "fused horizontal RMS {fused_rms} m vs raw GPS {gps_rms} m"
    );

    // Innovations are consistent with their covariance on this run: a consistent filter's
    // innovations are white, so the mean NIS of its N accepted fixes is χ²(3N)/N, inside
    // the two-sided 95 % bounds (N = 516: [2.79, 3.21]) — the claim docs/rd08.md makes
    // for seed 1.
    let (lo, hi) = fused.nis_bounds.unwrap();
    let nis = fused.mean_nis.unwrap();
    assert!(
        (lo..=hi).contains(&nis),
        "mean NIS {nis} outside its 95 % bounds [{lo}, {hi}]"
    );
}

#[test]
fn literal_and_consistent_q_both_run_and_differ() {
    let mut scenario = Scenario::default();
    let case = default_case();
    let (_, consistent) = scenario.run(case, false).unwrap();
    scenario.q_variant = fusekit_models::rd08::QVariant::Literal;
    let (_, literal) = scenario.run(case, false).unwrap();
    // Eq. 29 as printed is 100× the consistent Q at 100 Hz: the unaided INS claims a far
    // larger uncertainty, so its NEES is far smaller for the same errors.
    assert_eq!(consistent.position.rms, literal.position.rms);
    assert!(
        literal.mean_nees < consistent.mean_nees / 5.0,
        "{} vs {}",
        literal.mean_nees,
        consistent.mean_nees
    );

    // With GPS (docs/rd08.md, erratum 3): the estimates stay within 1 % of each other —
    // the fixes pin them whatever Q says — while the literal Q's larger P brings the NEES
    // down by a factor of more than 2 (seed 1: 25.2 against 82.3).
    let (_, literal) = scenario.run(case, true).unwrap();
    scenario.q_variant = fusekit_models::rd08::QVariant::Consistent;
    let (_, consistent) = scenario.run(case, true).unwrap();
    for (what, a, b) in [
        (
            "position",
            literal.position.rms_norm(),
            consistent.position.rms_norm(),
        ),
        (
            "velocity",
            literal.velocity.rms_norm(),
            consistent.velocity.rms_norm(),
        ),
    ] {
        assert!(
            (a / b - 1.0).abs() < 0.01,
            "{what} RMS: literal {a}, consistent {b}"
        );
    }
    assert!(
        literal.mean_nees < consistent.mean_nees / 2.0,
        "with GPS: NEES {} (literal) vs {} (consistent)",
        literal.mean_nees,
        consistent.mean_nees
    );
}

#[test]
fn scenario_round_trips_through_toml() {
    let s = Scenario::default();
    let text = toml::to_string(&s).unwrap();
    assert_eq!(Scenario::from_toml_str(&text).unwrap(), s);
    let tweaked =
        Scenario::from_toml_str("seed = 7\nduration_s = 20.0\n[sensors]\ngps_rate_hz = 5.0\n")
            .unwrap();
    assert_eq!(
        (
            tweaked.seed,
            tweaked.duration_s,
            tweaked.sensors.gps_rate_hz
        ),
        (7, 20.0, 5.0)
    );
    assert!(Scenario::from_toml_str("duration_s = -1.0").is_err());
    assert!(Scenario::from_toml_str("engine = \"kalman9000\"").is_err());
}

#[test]
fn ins_and_gps_pass_the_conformance_suite_along_the_flight() {
    use fusekit::testing::{check_measurement_model, check_process_model, Tolerance};
    use fusekit_models::ins::{Ins, NU};
    use nalgebra::SVector;

    let scenario = Scenario::default();
    let case = default_case();
    let samples: Vec<_> = [0.0, 0.2, 2.0, 4.9, 15.0, 26.0, 28.0, 40.0]
        .iter()
        .map(|&t| {
            let k = case.flight.samples.iter().position(|s| s.t >= t).unwrap();
            let s = &case.flight.samples[k];
            let u = SVector::<f64, NU>::from_column_slice(&[
                s.omega_ib[0],
                s.omega_ib[1],
                s.omega_ib[2],
                s.f_b[0],
                s.f_b[1],
                s.f_b[2],
            ]);
            (case.truth[k], u, s.t)
        })
        .collect();
    let report = check_process_model(&Ins, &samples, Tolerance::default()).unwrap();
    assert_eq!(report.samples, 8);
    let states: Vec<_> = samples.iter().map(|s| s.0).collect();
    check_measurement_model(&scenario.gps_model(), &states, Tolerance::default()).unwrap();
}

/// The unrecorded run (the benchmarks' "filtering only") makes the same filter calls as
/// the recorded one: the same innovations and final estimate, to the bit, every engine.
#[test]
fn an_unrecorded_run_filters_exactly_like_a_recorded_one() {
    use fusekit::run::Recording;
    use fusekit::EngineKind;
    use fusekit_models::rd08::run_flight;
    let base = Scenario::default().with_duration_s(5.0);
    let case = case(base.duration_s);
    let gps = base.gps_model();
    let t_end = case.log.imu.last().unwrap().t;
    for engine in [EngineKind::Ekf, EngineKind::Eskf, EngineKind::Ukf] {
        let scenario = base.clone().with_engine(engine);
        let x0 = scenario.initial_estimate(&case.truth[0]);
        let build = || scenario.build_filter_at(x0, case.log.imu[0].t).unwrap();
        let (mut a, mut b) = (build(), build());
        let recorded = run_flight(
            &mut a,
            &case.log.imu,
            &case.log.gps,
            &gps,
            t_end,
            Recording::Every(1),
            &mut (),
        )
        .unwrap();
        let bare = run_flight(
            &mut b,
            &case.log.imu,
            &case.log.gps,
            &gps,
            t_end,
            Recording::Final,
            &mut (),
        )
        .unwrap();
        assert_eq!(bare.estimates.len(), 1, "{engine:?}");
        assert!(recorded.estimates.len() > 400, "{engine:?}");
        assert_eq!(
            bare.estimates.last(),
            recorded.estimates.last(),
            "{engine:?}"
        );
        assert!(!bare.innovations.is_empty());
        assert_eq!(
            bare.innovations.len(),
            recorded.innovations.len(),
            "{engine:?}"
        );
        for (x, y) in bare.innovations.iter().zip(&recorded.innovations) {
            assert_eq!(x.residual, y.residual, "{engine:?}");
            assert_eq!(x.nis, y.nis, "{engine:?}");
        }
        assert_eq!(bare.wall_time_s, 0.0);
        assert!(recorded.wall_time_s > 0.0);
    }
}

/// The particle filter is one more engine by name in the comparison: its row sits between
/// the others with the same grid and scoring, a smoother asked for is reported missing
/// rather than left out unsaid, and its particles follow the run's seed (reproducible, and
/// another run of a campaign draws others).
#[test]
fn the_particle_filter_runs_by_name_in_the_comparison() {
    use fusekit::engine::ParticleConfig;
    use fusekit::EngineKind;
    let case = case(3.0);
    let scenario = Scenario::default()
        .with_duration_s(3.0)
        .with_smoother(true)
        .with_particle(ParticleConfig::default().with_particles(200));
    let engines = [EngineKind::Eskf, EngineKind::Particle];
    let runs = scenario.compare(case, &engines, &mut ()).unwrap();
    let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        ["ESKF + GPS", "ESKF + GPS + RTS", "PF + GPS", "INS only"]
    );
    let pf = &runs[2];
    assert_eq!(pf.run.estimates.len(), case.truth.len());
    assert_eq!(pf.run.innovations.len(), runs[0].run.innovations.len());
    assert!(pf.metrics.position.rms.iter().all(|v| v.is_finite()));
    let note = "PF + GPS: no smoother: the particle filter has none";
    let table = fusekit_models::report::comparison_table(&runs);
    assert!(table.contains(note), "{table}");
    assert!(runs
        .iter()
        .all(|r| r.label == "PF + GPS" || r.note.is_none()));
    // The scenario's gate reaches the particle filter unless `[particle]` sets its own.
    let gated = |particle: ParticleConfig| {
        let s = scenario
            .clone()
            .with_engine(EngineKind::Particle)
            .with_particle(particle)
            .with_filter(fusekit::KalmanConfig::default().with_gate_probability(Some(0.99)));
        match s.build_filter_at(case.truth[0], 0.0).unwrap() {
            fusekit::Engine::Particle(f) => f.config().gate_probability,
            _ => unreachable!("built as the particle filter"),
        }
    };
    assert_eq!(gated(ParticleConfig::default()), Some(0.99));
    assert_eq!(
        gated(ParticleConfig::default().with_gate_probability(Some(0.5))),
        Some(0.5)
    );

    let final_bits = |s: &Scenario| {
        let (run, _) = s
            .clone()
            .with_engine(EngineKind::Particle)
            .run(case, true)
            .unwrap();
        run.estimates.last().unwrap().x.map(f64::to_bits)
    };
    assert_eq!(
        final_bits(&scenario),
        pf.run.estimates.last().unwrap().x.map(f64::to_bits)
    );
    // The same sensors, other particles: the draws follow the particle seed, and the run's
    // seed enters it too.
    let other_draws = scenario
        .clone()
        .with_particle(scenario.particle.with_seed(1));
    assert_ne!(final_bits(&scenario), final_bits(&other_draws));
    let other_run = scenario.clone().with_seed(scenario.seed + 1);
    assert_ne!(scenario.particle_seed(), other_run.particle_seed());
}

/// The fixed-lag row of the comparison: the ESKF's estimate at every step given the fixes
/// up to 2 s later. Over the run's last lag no later fix exists, so there it is the RTS
/// smoother's estimate to the bit (the same forward run, the same backward recursion from
/// the same end); everywhere else it has seen 20 more fixes than the filter had, and on the
/// paper's case its position RMS is below the filter's on every axis (measured 1.90 / 1.68
/// / 2.32 m against 3.43 / 3.20 / 2.77; the RTS's, which has seen every fix, 1.09 / 1.01 /
/// 2.38 — one realisation need not order the two smoothers).
#[test]
fn the_fixed_lag_row_is_the_rts_over_the_last_lag_and_beats_the_filter() {
    use fusekit::EngineKind;
    let case = default_case();
    let scenario = Scenario::default()
        .with_smoother(true)
        .with_fixed_lag_s(Some(2.0));
    let runs = scenario
        .compare(case, &[EngineKind::Eskf], &mut ())
        .unwrap();
    let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "ESKF + GPS",
            "ESKF + GPS + RTS",
            "ESKF + GPS + FL 2 s",
            "INS only"
        ]
    );
    let (filter, rts, lagged) = (&runs[0], &runs[1], &runs[2]);
    assert_eq!(lagged.run.estimates.len(), filter.run.estimates.len());
    let end = filter.run.estimates.last().unwrap().t;
    let mut last_lag = 0;
    for (l, s) in lagged.run.estimates.iter().zip(&rts.run.estimates) {
        assert_eq!(l.t, s.t);
        if l.t > end - 2.0 + 1e-6 {
            assert_eq!(l.x.map(f64::to_bits), s.x.map(f64::to_bits), "t = {}", l.t);
            assert_eq!(l.p.map(f64::to_bits), s.p.map(f64::to_bits), "t = {}", l.t);
            last_lag += 1;
        }
    }
    assert!(last_lag >= 199, "{last_lag} steps in the last lag");
    for k in 0..3 {
        let rms = |r: &fusekit_models::rd08::NamedRun| r.metrics.position.rms[k];
        assert!(
            rms(lagged) < rms(filter),
            "axis {k}: filter {}, FL {}",
            rms(filter),
            rms(lagged)
        );
    }
}

/// The boost/coast IMM row: two modes of the ESKF, weighed by the GPS innovations. Its
/// mode probabilities sum to one at every step and start in the boost; GPS position fixes
/// cannot tell the modes apart here (at 10 Hz their innovation covariances differ by far
/// less than R), so the boost probability follows the Markov chain alone,
/// `p(t) = b/(a+b) + (1 − b/(a+b)) e^{−(a+b)t}` (a = 0.3/s out of the boost, b = 10⁻³/s
/// back): 0.549 at 2 s, 0.167 at 6 s — within 0.01, the likelihood ratios' wander over a
/// few seconds of fixes (measured below 0.001). The note under the table says so.
#[test]
fn the_imm_row_weighs_boost_and_coast_and_says_how() {
    use fusekit::EngineKind;
    use fusekit_models::rd08::imm::{imm_flight, ImmModes};
    let case = case(10.0);
    let scenario = Scenario::default()
        .with_duration_s(10.0)
        .with_engine(EngineKind::Eskf)
        .with_imm(Some(ImmModes::default()));
    let runs = scenario
        .compare(case, &[EngineKind::Eskf], &mut ())
        .unwrap();
    let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(labels, ["ESKF + GPS", "ESKF + GPS + IMM", "INS only"]);
    let note = runs[1].note.as_deref().unwrap();
    assert!(
        note.starts_with("boost mode probability at t = 2, 4, 6, 10, 30 s after ignition: 0.5"),
        "{note}"
    );
    assert_eq!(runs[1].run.estimates.len(), case.truth.len());

    let data = scenario.flight_data(case, true).unwrap();
    let x0 = scenario.initial_estimate(&case.truth[0]);
    let (run, probabilities) =
        imm_flight(&scenario, &ImmModes::default(), x0, &data, &mut ()).unwrap();
    assert_eq!(run.estimates.len(), runs[1].run.estimates.len());
    assert!(probabilities
        .iter()
        .all(|r| (r.probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-12));
    assert!(
        probabilities[0].probabilities[0] > 0.99,
        "{:?}",
        probabilities[0]
    );
    let (a, b) = (0.3, 1e-3);
    let chain = |t: f64| b / (a + b) + (1.0 - b / (a + b)) * (-(a + b) * t).exp();
    for t in [2.0, 6.0] {
        let p = probabilities
            .iter()
            .find(|r| r.t >= data.ignition + t - 1e-9)
            .unwrap()
            .probabilities[0];
        assert!(
            (p - chain(t)).abs() < 0.01,
            "t = {t}: {p} against {}",
            chain(t)
        );
    }
}
