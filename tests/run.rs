//! The runner (`fusekit::run`): the order of events, validation of the streams, errors
//! with their place and the partial record, engines by name, one `P₀` for every engine,
//! smoothing on the run's grid, state-dependent measurement noise.

use fusekit::engine::Gate;
use fusekit::run::{
    run, smooth, InputStream, MeasurementSource, OutOfSpan, Recording, RunConfig, RunError,
    RunObserver, Stream,
};
use fusekit::{
    Continuous, EngineKind, Euclidean, Filter, FilterBuilder, FilterError, Innovation,
    MeasurementModel, ProcessModel, ProcessNoise, Scalar,
};
use nalgebra::{SMatrix, SVector};

use crate::common::linear::CvLine;

// ------------------------------------------------------------------ a filter that traces

/// What the runner asked of a [`Trace`] filter.
#[derive(Debug, Clone, PartialEq)]
enum Call {
    /// Predict from the first time to the second, with this input.
    Predict(f64, f64, f64),
    /// Update at this time with this measurement value (the tests put a tag in it).
    Update(f64, f64),
}

/// A filter of one state that records every call; it fails on a measurement of `fail_on`.
#[derive(Debug, Clone, Default)]
struct Trace {
    t: f64,
    calls: Vec<Call>,
    fail_on: Option<f64>,
}

impl Filter<1, 1, 1> for Trace {
    fn time(&self) -> f64 {
        self.t
    }
    fn predict(&mut self, u: &SVector<f64, 1>, dt: f64) -> fusekit::error::Result<()> {
        self.calls.push(Call::Predict(self.t, self.t + dt, u[0]));
        self.t += dt;
        Ok(())
    }
    fn update_gated<H, const M: usize>(
        &mut self,
        _model: &H,
        z: &SVector<f64, M>,
        _gate: Gate,
    ) -> fusekit::error::Result<Innovation<M>>
    where
        H: MeasurementModel<1, M>,
    {
        if self.fail_on == Some(z[0]) {
            return Err(FilterError::NotPositiveDefinite { which: "test" });
        }
        self.calls.push(Call::Update(self.t, z[0]));
        Ok(Innovation {
            t: self.t,
            residual: *z,
            covariance: SMatrix::identity(),
            nis: z[0],
            accepted: z[0] < 100.0,
            iterations: 1,
        })
    }
    fn estimate(&self) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(self.t)
    }
    fn covariance(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::identity()
    }
}

/// A scalar measurement of the single state (any model will do for [`Trace`]).
#[derive(Debug)]
struct Tag;
impl MeasurementModel<1, 1> for Tag {
    fn measure<S: Scalar>(&self, x: &SVector<S, 1>) -> SVector<S, 1> {
        *x
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::identity()
    }
}

fn tags(name: &str, times: &[f64], tags: &[f64]) -> Stream<Tag, 1> {
    let values = tags.iter().map(|&v| SVector::<f64, 1>::new(v)).collect();
    Stream::new(name, Tag, times.to_vec(), values).unwrap()
}

/// Inputs 0, 10, 20, … held over the grid 0, 1, 2, 3.
fn grid3() -> InputStream<1> {
    let t = [0.0, 1.0, 2.0, 3.0];
    let u: Vec<_> = (0..4)
        .map(|k| SVector::<f64, 1>::new(10.0 * k as f64))
        .collect();
    InputStream::zero_order_hold(&t, &u).unwrap()
}

#[test]
fn interleaved_streams_and_equal_stamps_run_in_time_then_stream_order() {
    let mut a = tags("a", &[0.0, 1.5, 2.0], &[1.0, 2.0, 3.0]);
    let mut b = tags("b", &[0.5, 1.5, 2.0 + 4e-10, 3.0], &[4.0, 5.0, 6.0, 7.0]);
    let mut f = Trace::default();
    let record = run(
        &mut f,
        &grid3(),
        &mut [&mut b, &mut a],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap();
    use Call::*;
    let expected = vec![
        // At the start, before the first step.
        Predict(0.0, 0.0, 0.0),
        Update(0.0, 1.0),
        // Interval (0, 1]: b at 0.5 with the interval's input, then the step's end.
        Predict(0.0, 0.5, 0.0),
        Update(0.5, 4.0),
        Predict(0.5, 1.0, 0.0),
        // (1, 2]: the two at 1.5 in the order the streams were given (b first); a at 2.0
        // and b at 2.0 + 0.4 ns (within the tolerance: fused at 2.0), a first by time.
        Predict(1.0, 1.5, 10.0),
        Update(1.5, 5.0),
        Predict(1.5, 1.5, 10.0),
        Update(1.5, 2.0),
        Predict(1.5, 2.0, 10.0),
        Update(2.0, 3.0),
        Predict(2.0, 2.0, 10.0),
        Update(2.0, 6.0),
        Predict(2.0, 2.0, 10.0),
        // (2, 3]: b at the last grid time.
        Predict(2.0, 3.0, 20.0),
        Update(3.0, 7.0),
        Predict(3.0, 3.0, 20.0),
    ];
    assert_eq!(f.calls, expected);
    assert_eq!(record.steps, 3);
    assert_eq!(record.estimates.len(), 4);
    assert_eq!(
        record.estimates.iter().map(|e| e.t).collect::<Vec<_>>(),
        [0.0, 1.0, 2.0, 3.0]
    );
    let counts: Vec<_> = record.streams.iter().map(|s| s.innovations.len()).collect();
    assert_eq!(counts, [4, 3]);
    assert_eq!(record.streams[0].name, "b");
    assert_eq!(record.streams[1].innovations[1].index, 1);
    assert_eq!(b.innovations().len(), 4);
}

#[test]
fn recording_every_k_steps_and_the_final_estimate() {
    let times: Vec<f64> = (0..=10).map(|k| k as f64).collect();
    let inputs = InputStream::zero_order_hold(&times, &[SVector::zeros(); 11]).unwrap();
    let every3 = RunConfig::default().with_recording(Recording::Every(3));
    let r = run(&mut Trace::default(), &inputs, &mut [], &every3, &mut ()).unwrap();
    let t: Vec<f64> = r.estimates.iter().map(|e| e.t).collect();
    assert_eq!(t, [0.0, 3.0, 6.0, 9.0, 10.0]);
    let last = RunConfig::default().with_recording(Recording::Final);
    let r = run(&mut Trace::default(), &inputs, &mut [], &last, &mut ()).unwrap();
    assert_eq!(r.estimates.len(), 1);
    assert_eq!((r.estimates[0].t, r.steps), (10.0, 10));
    let zero = RunConfig::default().with_recording(Recording::Every(0));
    assert!(run(&mut Trace::default(), &inputs, &mut [], &zero, &mut ()).is_err());
}

#[test]
fn a_run_may_start_mid_grid_and_stop_at_a_grid_time() {
    let mut f = Trace {
        t: 1.0,
        ..Trace::default()
    };
    let config = RunConfig::default().with_until(Some(2.0));
    let mut late = tags("late", &[1.0, 1.5, 2.0], &[1.0, 2.0, 3.0]);
    let record = run(&mut f, &grid3(), &mut [&mut late], &config, &mut ()).unwrap();
    assert_eq!(record.steps, 1);
    assert_eq!(f.time(), 2.0);
    assert_eq!(record.streams[0].innovations.len(), 3);
    // An end between grid times would leave what lies after the last step unfused.
    let between = RunConfig::default().with_until(Some(2.5));
    let err = run(&mut f.clone(), &grid3(), &mut [], &between, &mut ()).unwrap_err();
    assert!(matches!(err, RunError::Span { .. }), "{err}");
}

#[test]
fn samples_outside_the_span_are_refused_or_dropped_and_counted() {
    let mut early = tags("early", &[-0.5, 0.5, 3.5, 4.0], &[1.0, 2.0, 3.0, 4.0]);
    let err = run(
        &mut Trace::default(),
        &grid3(),
        &mut [&mut early],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap_err();
    match &err {
        RunError::OutOfSpan {
            stream,
            index,
            t,
            count,
            ..
        } => assert_eq!((stream.as_str(), *index, *t, *count), ("early", 0, -0.5, 3)),
        other => panic!("{other}"),
    }
    assert!(
        err.to_string()
            .contains("\"early\", sample 0 at t = -0.5 s"),
        "{err}"
    );

    let drop = RunConfig::default().with_out_of_span(OutOfSpan::Drop);
    let mut f = Trace::default();
    let record = run(&mut f, &grid3(), &mut [&mut early], &drop, &mut ()).unwrap();
    assert_eq!(record.streams[0].dropped, 3);
    assert_eq!(record.streams[0].innovations.len(), 1);
    assert_eq!(early.innovations()[0].residual[0], 2.0);
}

#[test]
fn malformed_streams_are_refused_with_the_sample() {
    let err = Stream::<Tag, 1>::new("gps", Tag, vec![0.0, 2.0, 1.0], vec![SVector::zeros(); 3])
        .unwrap_err();
    assert_eq!((err.stream.as_str(), err.index), ("gps", 2));
    let err = Stream::<Tag, 1>::new("gps", Tag, vec![0.0, f64::NAN], vec![SVector::zeros(); 2])
        .unwrap_err();
    assert_eq!(err.index, 1);
    assert!(Stream::<Tag, 1>::new("gps", Tag, vec![0.0], vec![SVector::zeros(); 2]).is_err());
    let nan = SVector::<f64, 1>::new(f64::NAN);
    let err =
        InputStream::zero_order_hold(&[0.0, 1.0, 2.0], &[SVector::zeros(), nan, nan]).unwrap_err();
    assert_eq!((err.stream.as_str(), err.index), ("input", 1));
    assert!(InputStream::<1>::new(vec![0.0, 0.0], vec![SVector::zeros()]).is_err());

    // A non-finite value is named before anything runs.
    let mut bad = tags("baro", &[0.5, 1.5], &[1.0, f64::INFINITY]);
    let mut f = Trace::default();
    let err = run(
        &mut f,
        &grid3(),
        &mut [&mut bad],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap_err();
    assert!(
        matches!(&err, RunError::InvalidSample { stream, index: 1, .. } if stream == "baro"),
        "{err}"
    );
    assert!(f.calls.is_empty(), "nothing ran");
}

/// A source of someone else's making whose stamps go back mid-stream (a fix at 1.5 s
/// after one at 2.0 s), with a second source that is fine.
struct Backwards;

impl MeasurementSource<Trace, 1, 1, 1> for Backwards {
    fn name(&self) -> &str {
        "stale"
    }
    fn dof(&self) -> usize {
        1
    }
    fn times(&self) -> &[f64] {
        &[0.5, 2.0, 1.5, 2.5]
    }
    fn check(&self, _index: usize) -> Result<(), String> {
        Ok(())
    }
    fn update(
        &mut self,
        _filter: &mut Trace,
        index: usize,
    ) -> fusekit::error::Result<fusekit::run::InnovationSummary> {
        panic!("sample {index} fused from a refused stream")
    }
}

/// Time going backwards mid-stream is refused before anything runs, whoever wrote the
/// source: the error names the stream, the sample and both times, and the filter is as it
/// was (nothing predicted, nothing fused).
#[test]
fn a_stream_whose_time_goes_back_is_refused_before_anything_runs() {
    let mut good = tags("good", &[0.25, 1.0], &[1.0, 2.0]);
    let mut f = Trace::default();
    let err = run(
        &mut f,
        &grid3(),
        &mut [&mut good, &mut Backwards],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap_err();
    match &err {
        RunError::InvalidSample {
            stream,
            index,
            what,
        } => {
            assert_eq!((stream.as_str(), *index), ("stale", 2));
            assert_eq!(what, "time 1.5 s is not after the previous one, 2 s");
        }
        other => panic!("{other}"),
    }
    assert_eq!(f.calls, vec![], "nothing ran");
    assert_eq!(f.t.to_bits(), 0f64.to_bits());
}

/// Counts what the observer hears.
#[derive(Default)]
struct Heard {
    predicts: usize,
    updates: usize,
    rejects: usize,
    errors: Vec<(f64, Option<usize>, usize)>,
    steps: usize,
}

impl RunObserver for Heard {
    fn on_predict(&mut self, _t: f64) {
        self.predicts += 1;
    }
    fn on_update(&mut self, _stream: usize, _i: &fusekit::run::InnovationSummary) {
        self.updates += 1;
    }
    fn on_reject(&mut self, _stream: usize, _i: &fusekit::run::InnovationSummary) {
        self.rejects += 1;
    }
    fn on_error(&mut self, _e: &FilterError, t: f64, stream: Option<usize>, index: usize) {
        self.errors.push((t, stream, index));
    }
    fn on_step(&mut self, _k: usize, _t: f64) {
        self.steps += 1;
    }
}

#[test]
fn a_filter_error_stops_the_run_with_its_place_and_the_partial_record() {
    // The filter refuses the measurement tagged 9 (sample 2 of stream "b", at 2.5 s); the
    // one tagged 500 is gated (NIS above 100 in the trace).
    let mut a = tags("a", &[0.5], &[500.0]);
    let mut b = tags("b", &[1.0, 2.0, 2.5, 2.9], &[1.0, 2.0, 9.0, 3.0]);
    let mut f = Trace {
        fail_on: Some(9.0),
        ..Trace::default()
    };
    let mut heard = Heard::default();
    let err = run(
        &mut f,
        &grid3(),
        &mut [&mut a, &mut b],
        &RunConfig::default(),
        &mut heard,
    )
    .unwrap_err();
    let RunError::Filter {
        t,
        stream,
        index,
        source,
        partial,
    } = &err
    else {
        panic!("{err}");
    };
    assert_eq!((*t, stream.as_deref(), *index), (2.5, Some("b"), 2));
    assert_eq!(*source, FilterError::NotPositiveDefinite { which: "test" });
    assert_eq!(
        err.to_string(),
        "at t = 2.5 s, update of stream \"b\" with sample 2: test is not positive definite"
    );
    // Recorded until then: the start and two steps; "a"'s gated update, "b"'s two.
    assert_eq!(partial.estimates.len(), 3);
    assert_eq!(partial.steps, 2);
    assert_eq!(partial.streams[0].rejected(), 1);
    assert_eq!(partial.streams[1].innovations.len(), 2);
    assert_eq!((heard.updates, heard.rejects, heard.steps), (2, 1, 2));
    assert_eq!(heard.errors, [(2.5, Some(1), 2)]);
    assert_eq!(f.time(), 2.5, "the filter holds its last good state");
}

#[test]
fn a_predict_error_names_the_input_step() {
    // The Kalman engines refuse a non-finite input; a non-finite input cannot reach them
    // through an InputStream, so a diverging model is used instead.
    #[derive(Clone)]
    struct Blowup;
    impl ProcessModel<1, 1> for Blowup {
        fn derivative<S: Scalar>(
            &self,
            x: &SVector<S, 1>,
            _u: &SVector<S, 1>,
            t: f64,
        ) -> SVector<S, 1> {
            // Finite before t = 1.5 s, an overflow after it.
            if t > 1.5 {
                *x * S::from_f64(1e308) * S::from_f64(1e308)
            } else {
                *x * S::from_f64(0.0)
            }
        }
    }
    let mut f = FilterBuilder::new(Continuous::new(Blowup), Euclidean)
        .initial(SVector::<f64, 1>::new(1.0), SMatrix::identity())
        .noise(ProcessNoise::from_inputs(SMatrix::identity()))
        .ekf()
        .unwrap();
    let err = run(&mut f, &grid3(), &mut [], &RunConfig::default(), &mut ()).unwrap_err();
    let RunError::Filter {
        t,
        stream,
        index,
        partial,
        ..
    } = &err
    else {
        panic!("{err}");
    };
    assert_eq!((*t, stream.as_deref(), *index), (1.0, None, 1));
    assert!(
        err.to_string()
            .starts_with("at t = 1 s, predict over input step 1: "),
        "{err}"
    );
    assert_eq!(partial.estimates.len(), 2);
    assert_eq!(f.time(), 1.0);

    // A predict to a measurement's stamp that fails is the input step's failure too.
    let mut g = FilterBuilder::new(Continuous::new(Blowup), Euclidean)
        .initial(SVector::<f64, 1>::new(1.0), SMatrix::identity())
        .noise(ProcessNoise::from_inputs(SMatrix::identity()))
        .ekf()
        .unwrap();
    let mut late = tags("late", &[1.75], &[1.0]);
    let err = run(
        &mut g,
        &grid3(),
        &mut [&mut late],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap_err();
    assert!(
        matches!(&err, RunError::Filter { t, stream: None, index: 1, .. } if *t == 1.0),
        "{err}"
    );
}

// ------------------------------------------------------------------ real engines

// The cart is the shared constant-velocity body on a line, `CvLine`: x = [position,
// velocity], u = [acceleration].

#[derive(Debug)]
/// Position with a noise that grows with the distance from the origin: `σ = 0.1 + 0.01|x|`.
struct Ranging;
impl MeasurementModel<2, 1> for Ranging {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        SVector::<S, 1>::new(x[0])
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(0.01)
    }
    fn noise_at(&self, x: &SVector<f64, 2>, _t: f64) -> SMatrix<f64, 1, 1> {
        let s = 0.1 + 0.01 * x[0].abs();
        SMatrix::<f64, 1, 1>::new(s * s)
    }
}

fn cart_case() -> (InputStream<1>, Vec<f64>, Vec<SVector<f64, 1>>) {
    let times: Vec<f64> = (0..=200).map(|k| k as f64 * 0.01).collect();
    let u = vec![SVector::<f64, 1>::new(1.0); 201];
    let stamps: Vec<f64> = (1..=20).map(|k| k as f64 * 0.1).collect();
    // Deterministic "noise" of a few cm.
    let z = stamps
        .iter()
        .enumerate()
        .map(|(k, t)| {
            SVector::<f64, 1>::new(0.5 * t * t + 0.03 * ((k * 7919) % 13) as f64 / 13.0 - 0.015)
        })
        .collect();
    (InputStream::zero_order_hold(&times, &u).unwrap(), stamps, z)
}

fn cart_builder(gain: f64) -> FilterBuilder<Continuous<CvLine>, Euclidean, 2, 2, 1> {
    FilterBuilder::new(Continuous::new(CvLine), Euclidean)
        .initial(SVector::zeros(), SMatrix::<f64, 2, 2>::identity() * gain)
        .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(1e-4)))
        .smoothing(true)
}

#[test]
fn every_engine_by_name_from_one_p0_agrees_on_a_linear_gaussian_model() {
    let (inputs, stamps, z) = cart_case();
    let builder = cart_builder(1.0);
    let mut results = Vec::new();
    for name in ["ekf", "eskf", "ukf"] {
        let mut filter = builder.build_named(name).unwrap();
        assert_eq!(filter.kind().name(), name);
        let mut pos = Stream::new("pos", Ranging, stamps.clone(), z.clone()).unwrap();
        let record = run(
            &mut filter,
            &inputs,
            &mut [&mut pos],
            &RunConfig::default(),
            &mut (),
        )
        .unwrap();
        let smoothed = smooth(&filter, &record.estimates, 1e-9).unwrap();
        assert_eq!(smoothed.len(), record.estimates.len());
        results.push((record, smoothed));
    }
    // A linear model with a state-dependent but state-independent-in-H noise: the three
    // engines are the same Kalman filter to round-off (the UKF's sigma points are exact
    // for linear maps); R(x̄) is evaluated at the same prior by each.
    let (ekf, _) = &results[0];
    for (other, _) in &results[1..] {
        for (a, b) in ekf.estimates.iter().zip(&other.estimates) {
            assert!((a.x - b.x).amax() < 1e-9, "{} vs {}", a.x, b.x);
            assert!((a.p - b.p).amax() < 1e-9);
        }
    }
    // The smoothed estimates sit on the grid and are no less certain than the filtered.
    for (record, smoothed) in &results {
        for (f, s) in record.estimates.iter().zip(smoothed) {
            assert_eq!(f.t, s.t);
            assert!(s.p[(0, 0)] <= f.p[(0, 0)] * (1.0 + 1e-9));
        }
    }
    assert!("kalman".parse::<EngineKind>().is_err());
    assert_eq!(
        builder.build_named("pf").unwrap().kind(),
        EngineKind::Particle
    );
}

#[test]
fn the_engines_use_the_state_dependent_noise() {
    // Far from the origin R(x) grows, so the innovation covariance S = H P Hᵀ + R(x̄) does.
    let builder = cart_builder(1e-6);
    for kind in EngineKind::ALL {
        let mut near = builder.build(kind).unwrap();
        let mut far = FilterBuilder::new(Continuous::new(CvLine), Euclidean)
            .initial(
                SVector::<f64, 2>::new(100.0, 0.0),
                SMatrix::identity() * 1e-6,
            )
            .noise(ProcessNoise::from_inputs(SMatrix::<f64, 1, 1>::new(1e-4)))
            .build(kind)
            .unwrap();
        let s_near = near
            .update(&Ranging, &SVector::<f64, 1>::new(0.0))
            .unwrap()
            .covariance[(0, 0)];
        let s_far = far
            .update(&Ranging, &SVector::<f64, 1>::new(100.0))
            .unwrap()
            .covariance[(0, 0)];
        // σ = 0.1 m near the origin, 1.1 m at 100 m; P adds 1e-6. The particle filter's S
        // is its particles' mean R(x) plus their spread's sample variance: 1 000 particles
        // of σ = 1e-3 m move R = σ(x)² by at most 2·1.1·0.01·3e-3 ≈ 7e-5 (3σ), the sample variance
        // by a few 1e-8, so 1e-4 holds it; the Gaussian engines are exact to round-off.
        let tolerance = if kind == EngineKind::Particle {
            1e-4
        } else {
            1e-9
        };
        assert!(
            (s_near - (0.01 + 1e-6)).abs() < tolerance,
            "{kind}: {s_near}"
        );
        assert!((s_far - (1.21 + 1e-6)).abs() < tolerance, "{kind}: {s_far}");
    }
}

#[test]
fn a_stream_gate_applies_whatever_the_filter_gate() {
    let builder = cart_builder(1e-4);
    let (inputs, stamps, mut z) = cart_case();
    z[10][0] += 5.0; // a 5 m outlier against σ ≈ 0.1 m
    for kind in EngineKind::ALL {
        let mut filter = builder.build(kind).unwrap();
        let mut pos = Stream::new("pos", Ranging, stamps.clone(), z.clone())
            .unwrap()
            .with_gate_probability(0.9999)
            .unwrap();
        let record = run(
            &mut filter,
            &inputs,
            &mut [&mut pos],
            &RunConfig::default(),
            &mut (),
        )
        .unwrap();
        assert_eq!(record.streams[0].rejected(), 1, "{kind}");
        assert!(!record.streams[0].innovations[10].accepted);
        assert_eq!(record.streams[0].accepted_nis().len(), 19);
        let mut ungated = Stream::new("pos", Ranging, stamps.clone(), z.clone()).unwrap();
        let mut filter = builder.build(kind).unwrap();
        let record = run(
            &mut filter,
            &inputs,
            &mut [&mut ungated],
            &RunConfig::default(),
            &mut (),
        )
        .unwrap();
        assert_eq!(record.streams[0].rejected(), 0, "{kind}");
    }
    assert!(Stream::<Ranging, 1>::new("pos", Ranging, vec![], vec![])
        .unwrap()
        .with_gate_probability(1.0)
        .is_err());
}

#[test]
fn smoothing_needs_the_history_from_the_start() {
    let (inputs, stamps, z) = cart_case();
    let mut filter = cart_builder(1.0).smoothing(false).ekf().unwrap();
    let mut pos = Stream::new("pos", Ranging, stamps, z).unwrap();
    let record = run(
        &mut filter,
        &inputs,
        &mut [&mut pos],
        &RunConfig::default(),
        &mut (),
    )
    .unwrap();
    assert!(matches!(
        smooth(&filter, &record.estimates, 1e-9),
        Err(FilterError::InvalidConfig { .. })
    ));
}

/// The trait object the runner takes can also be a user's own source.
#[test]
fn streams_of_different_sizes_run_side_by_side() {
    struct Velocity2;
    impl MeasurementModel<2, 2> for Velocity2 {
        fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> {
            SVector::<S, 2>::new(x[0], x[1])
        }
        fn noise(&self) -> SMatrix<f64, 2, 2> {
            SMatrix::identity() * 0.01
        }
    }
    let (inputs, stamps, z) = cart_case();
    let mut filter = cart_builder(1.0).ukf().unwrap();
    let mut pos = Stream::new("pos", Ranging, stamps.clone(), z).unwrap();
    let both: Vec<SVector<f64, 2>> = stamps
        .iter()
        .map(|t| SVector::<f64, 2>::new(0.5 * t * t, *t))
        .collect();
    let mut pv = Stream::new("pos+vel", Velocity2, stamps.clone(), both).unwrap();
    let mut streams: Vec<&mut dyn MeasurementSource<_, 2, 2, 1>> = vec![&mut pos, &mut pv];
    let record = run(
        &mut filter,
        &inputs,
        &mut streams,
        &RunConfig::default(),
        &mut (),
    )
    .unwrap();
    assert_eq!((record.streams[0].dof, record.streams[1].dof), (1, 2));
    assert_eq!(pv.innovations().len(), 20);
    assert!((filter.estimate()[1] - 2.0).abs() < 0.05);
}

/// A cart whose input noise is four times larger (σ twice) after t = 1 s: a motor that
/// vibrates once running.
#[derive(Clone)]
struct VibratingCart;
impl ProcessModel<2, 1> for VibratingCart {
    fn derivative<S: Scalar>(&self, x: &SVector<S, 2>, u: &SVector<S, 1>, t: f64) -> SVector<S, 2> {
        CvLine.derivative(x, u, t)
    }
    fn input_noise_at(&self, _x: &SVector<f64, 2>, t: f64) -> Option<SMatrix<f64, 1, 1>> {
        (t >= 1.0).then(|| SMatrix::<f64, 1, 1>::new(4e-4))
    }
}

#[test]
fn the_engines_use_the_state_and_time_dependent_input_noise() {
    let w = SMatrix::<f64, 1, 1>::new(1e-4);
    // The Gaussian engines' covariance, exactly; the particle filter's is a sample's.
    for kind in EngineKind::GAUSSIAN {
        let build = |at: f64| {
            FilterBuilder::new(Continuous::new(VibratingCart), Euclidean)
                .initial(SVector::zeros(), SMatrix::identity() * 1e-6)
                .noise(ProcessNoise::from_inputs(w))
                .at(at)
                .build(kind)
                .unwrap()
        };
        let u = SVector::<f64, 1>::new(0.0);
        let (mut quiet, mut loud) = (build(0.0), build(1.0));
        quiet.predict(&u, 0.01).unwrap();
        loud.predict(&u, 0.01).unwrap();
        // The velocity variance grows by W ΔT² (the default scaling): 1e-8, then 4e-8.
        let grow = |f: &fusekit::Engine<_, _, 2, 2, 1>| f.covariance()[(1, 1)] - 1e-6;
        assert!(
            (grow(&quiet) - 1e-8).abs() < 1e-15,
            "{kind}: {}",
            grow(&quiet)
        );
        assert!(
            (grow(&loud) - 4e-8).abs() < 1e-15,
            "{kind}: {}",
            grow(&loud)
        );
    }
}

/// A predicted covariance that is positive definite only in name: two states whose
/// difference is known to 3e-7 of their spread (`P₀ = [[1, 1], [1, 1 + 1e-13]]`), a
/// model that never decorrelates them. Cholesky succeeds, but the gain would amplify
/// round-off by ~1e13: the smoother refuses, naming the time.
#[test]
fn the_smoother_refuses_a_numerically_singular_predicted_covariance() {
    #[derive(Clone)]
    struct Still;
    impl ProcessModel<2, 1> for Still {
        fn derivative<S: Scalar>(
            &self,
            x: &SVector<S, 2>,
            _u: &SVector<S, 1>,
            _t: f64,
        ) -> SVector<S, 2> {
            *x * S::from_f64(0.0)
        }
    }
    let p0 = SMatrix::<f64, 2, 2>::new(1.0, 1.0, 1.0, 1.0 + 1e-13);
    for kind in EngineKind::GAUSSIAN {
        let mut filter = FilterBuilder::new(Continuous::new(Still), Euclidean)
            .initial(SVector::zeros(), p0)
            .noise(ProcessNoise::additive(SMatrix::zeros()))
            .smoothing(true)
            .build(kind)
            .unwrap();
        let record = run(
            &mut filter,
            &grid3(),
            &mut [],
            &RunConfig::default(),
            &mut (),
        )
        .unwrap();
        match smooth(&filter, &record.estimates, 1e-9) {
            Err(FilterError::IllConditioned {
                t,
                ratio,
                threshold,
                ..
            }) => {
                assert_eq!(t, 3.0, "{kind}: the last step is the first one smoothed");
                assert!(ratio < 1e-12 && ratio < threshold, "{kind}: {ratio}");
            }
            other => panic!("{kind}: expected IllConditioned, got {other:?}"),
        }
    }
}
