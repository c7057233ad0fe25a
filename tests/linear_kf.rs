//! On a linear-Gaussian model the EKF, the error-state EKF and the UKF are the Kalman
//! filter: they reproduce a textbook filter, written out plainly below, to round-off; and
//! their smoothers reproduce a plain RTS smoother.
//!
//! The model is a 2-D constant-velocity target, x = [pₓ, p_y, vₓ, v_y], driven by an
//! acceleration input u = [aₓ, a_y], observed in position. It is built three ways (each
//! run through the EKF and the ESKF, both covariance-update forms, four noise set-ups):
//! - a [`DiscreteProcessModel`](fusekit::DiscreteProcessModel) with the exact zero-order-hold
//!   step (the shared `CvPlane`), wrapped in [`Discrete`];
//! - a continuous [`ProcessModel`] with Euler integration and `Φ = I + FΔT`, which is exactly
//!   the linear discrete model `x⁺ = (I + AΔT)x + B_cΔT u` (and so are the second-order and
//!   exponential transitions, since `A² = 0`);
//! - the same continuous model with RK4 and `Transition::ExactStep`: since `A² = 0`, RK4 is
//!   the exact discretisation, i.e. the first model again.

use fusekit::engine::Smoother;
use fusekit::Euclidean;
use fusekit::{
    Continuous, CovarianceUpdate, Discrete, Filter, Innovation, InputNoiseScaling, Integrator,
    Kalman, KalmanConfig, ProcessModel, ProcessNoise, Scalar, SigmaPoints, Transition, Ukf,
    UkfConfig,
};
use nalgebra::{Matrix2, Matrix4, SMatrix, SVector, Vector2, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::common::assert_close;
use crate::common::linear::{CvPlane, PlanePosition};

type Matrix4x2 = SMatrix<f64, 4, 2>;
type Matrix2x4 = SMatrix<f64, 2, 4>;

// ---------------------------------------------------------------------------------------
// The model, three ways
// ---------------------------------------------------------------------------------------

// The exact discrete step is the shared `CvPlane`; the position measurement the shared
// `PlanePosition`, with `r_matrix()`.

/// The continuous constant-velocity model ẋ = A x + B_c u.
struct CvContinuous;

impl ProcessModel<4, 2> for CvContinuous {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 4>,
        u: &SVector<S, 2>,
        _t: f64,
    ) -> SVector<S, 4> {
        Vector4::new(x[2], x[3], u[0], u[1])
    }
}

fn h_matrix() -> Matrix2x4 {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

fn r_matrix() -> Matrix2<f64> {
    Matrix2::new(4.0, 0.6, 0.6, 2.5)
}

/// Which linear discrete system a propagator amounts to.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// `B = [ΔT²/2 I; ΔT I]`.
    ZeroOrderHold,
    /// `B = [0; ΔT I]` (Euler).
    Euler,
}

// ---------------------------------------------------------------------------------------
// The textbook Kalman filter
// ---------------------------------------------------------------------------------------

fn f_matrix(dt: f64) -> Matrix4<f64> {
    let mut f = Matrix4::identity();
    f[(0, 2)] = dt;
    f[(1, 3)] = dt;
    f
}

fn b_matrix(kind: Kind, dt: f64) -> Matrix4x2 {
    let mut b = Matrix4x2::zeros();
    if kind == Kind::ZeroOrderHold {
        b[(0, 0)] = 0.5 * dt * dt;
        b[(1, 1)] = 0.5 * dt * dt;
    }
    b[(2, 0)] = dt;
    b[(3, 1)] = dt;
    b
}

/// The process noise the textbook expects.
#[derive(Debug, Clone, Copy)]
struct Noise {
    /// Per-sample input variance W: Q += B W Bᵀ (divided by ΔT with `InputNoiseScaling::Dt`).
    input: Option<Matrix2<f64>>,
    scaling: InputNoiseScaling,
    /// White-noise density: Q += Q_c ΔT.
    density: Option<Matrix4<f64>>,
    /// A fixed Q added at every predict.
    per_step: Option<Matrix4<f64>>,
}

impl Noise {
    fn framework(&self) -> ProcessNoise<2, 4> {
        ProcessNoise {
            input: self.input,
            scaling: self.scaling,
            additive_density: self.density,
            per_step: self.per_step,
        }
    }

    fn q(&self, kind: Kind, dt: f64) -> Matrix4<f64> {
        let mut q = Matrix4::zeros();
        if let Some(w) = self.input {
            let b = b_matrix(kind, dt);
            q += b * w * b.transpose();
            if self.scaling == InputNoiseScaling::Dt {
                q /= dt;
            }
        }
        if let Some(qc) = self.density {
            q += qc * dt;
        }
        if let Some(qd) = self.per_step {
            q += qd;
        }
        q
    }
}

fn w_matrix() -> Matrix2<f64> {
    Matrix2::new(0.09, 0.01, 0.01, 0.04)
}

fn qc_matrix() -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(0.01, 0.02, 0.05, 0.03))
}

fn noises() -> [Noise; 5] {
    [
        Noise {
            input: Some(w_matrix()),
            scaling: InputNoiseScaling::DtSquared,
            density: None,
            per_step: None,
        },
        Noise {
            input: None,
            scaling: InputNoiseScaling::DtSquared,
            density: Some(qc_matrix()),
            per_step: None,
        },
        Noise {
            input: Some(w_matrix()),
            scaling: InputNoiseScaling::DtSquared,
            density: Some(qc_matrix()),
            per_step: None,
        },
        Noise {
            input: Some(w_matrix()),
            scaling: InputNoiseScaling::Dt,
            density: None,
            per_step: None,
        },
        Noise {
            input: None,
            scaling: InputNoiseScaling::DtSquared,
            density: Some(qc_matrix()),
            per_step: Some(qc_matrix() * 0.3),
        },
    ]
}

/// x = Fx + Bu, P = FPFᵀ + Q, K = PHᵀ(HPHᵀ + R)⁻¹, and the covariance update in either form.
struct Textbook {
    kind: Kind,
    noise: Noise,
    form: CovarianceUpdate,
    x: Vector4<f64>,
    p: Matrix4<f64>,
    t: f64,
}

/// What the textbook update reports.
struct TextbookInnovation {
    residual: Vector2<f64>,
    s: Matrix2<f64>,
    nis: f64,
}

impl Textbook {
    fn predict(&mut self, u: &Vector2<f64>, dt: f64) {
        let f = f_matrix(dt);
        let b = b_matrix(self.kind, dt);
        self.x = f * self.x + b * u;
        self.p = f * self.p * f.transpose() + self.noise.q(self.kind, dt);
        self.t += dt;
    }

    fn update(&mut self, z: &Vector2<f64>) -> TextbookInnovation {
        let h = h_matrix();
        let r = r_matrix();
        let residual = z - h * self.x;
        let s = h * self.p * h.transpose() + r;
        let s_inv = s.try_inverse().expect("S invertible");
        let k = self.p * h.transpose() * s_inv;
        self.x += k * residual;
        let ikh = Matrix4::identity() - k * h;
        self.p = match self.form {
            CovarianceUpdate::Joseph => ikh * self.p * ikh.transpose() + k * r * k.transpose(),
            CovarianceUpdate::Standard => ikh * self.p,
            other => panic!("the textbook filter has no {other:?} update"),
        };
        TextbookInnovation {
            residual,
            s,
            nis: residual.dot(&(s_inv * residual)),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Scenario and comparison
// ---------------------------------------------------------------------------------------

/// One step of a scenario.
#[derive(Debug, Clone, Copy)]
enum Event {
    Predict { u: Vector2<f64>, dt: f64 },
    PredictTo { u: Vector2<f64>, t: f64 },
    Update { z: Vector2<f64> },
}

fn x0() -> Vector4<f64> {
    Vector4::new(10.0, -5.0, 1.0, 0.5)
}

fn p0() -> Matrix4<f64> {
    Matrix4::new(
        25.0, 2.0, 0.5, 0.0, //
        2.0, 16.0, 0.0, 0.3, //
        0.5, 0.0, 4.0, 0.2, //
        0.0, 0.3, 0.2, 3.0,
    )
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// ~50 predict/update cycles with seeded random steps, inputs and noisy measurements of a
/// simulated truth.
fn synchronous_scenario(seed: u64) -> Vec<Event> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = x0() + Vector4::new(3.0, -2.0, 0.5, -0.4);
    let mut events = Vec::new();
    for k in 0..50 {
        let dt = rng.random_range(0.05..0.5);
        let u = Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let a = u + Vector2::new(0.3 * gaussian(&mut rng), 0.2 * gaussian(&mut rng));
        truth = f_matrix(dt) * truth + b_matrix(Kind::ZeroOrderHold, dt) * a;
        events.push(Event::Predict { u, dt });
        // Skip a few updates so that the covariance also grows over several predicts.
        if k % 7 != 3 {
            let v = Vector2::new(2.0 * gaussian(&mut rng), 1.5 * gaussian(&mut rng));
            events.push(Event::Update {
                z: h_matrix() * truth + v,
            });
        }
    }
    events
}

/// Predicts on a fixed 0.1 s clock; measurements arrive at random stamps between ticks
/// (sometimes two in one interval, sometimes none): predict to the stamp, update, go on
/// to the next tick.
fn asynchronous_scenario(seed: u64) -> Vec<Event> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let tick = 0.1;
    let mut events = Vec::new();
    for k in 0..50 {
        let u = Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let start = k as f64 * tick;
        let count = rng.random_range(0..3);
        let mut stamps: Vec<f64> = (0..count)
            .map(|_| start + rng.random_range(0.0..tick))
            .collect();
        stamps.sort_by(f64::total_cmp);
        for t in stamps {
            events.push(Event::PredictTo { u, t });
            let z = Vector2::new(
                10.0 + t + 3.0 * gaussian(&mut rng),
                -5.0 + 0.5 * t + 3.0 * gaussian(&mut rng),
            );
            events.push(Event::Update { z });
        }
        events.push(Event::PredictTo {
            u,
            t: (k + 1) as f64 * tick,
        });
    }
    events
}

fn check_innovation(step: usize, got: &Innovation<2>, want: &TextbookInnovation) {
    assert!(got.accepted);
    assert_close(
        format_args!("event {step}: residual"),
        &got.residual,
        &want.residual,
        1e-10,
    );
    assert_close(
        format_args!("event {step}: S"),
        &got.covariance,
        &want.s,
        1e-10,
    );
    assert!(
        (got.nis - want.nis).abs() <= 1e-10 * (1.0 + want.nis),
        "event {step}: NIS {} vs textbook {}",
        got.nis,
        want.nis
    );
}

/// Runs the filter and the textbook through the same events, comparing after each one.
/// Returns the number of updates.
fn run_against_textbook<F: Filter<4, 4, 2>>(
    filter: &mut F,
    textbook: &mut Textbook,
    events: &[Event],
) -> usize {
    let sensor = PlanePosition { r: r_matrix() };
    let mut updates = 0;
    for (i, event) in events.iter().enumerate() {
        match *event {
            Event::Predict { u, dt } => {
                filter.predict(&u, dt).unwrap();
                textbook.predict(&u, dt);
            }
            Event::PredictTo { u, t } => {
                let dt = t - textbook.t;
                filter.predict_to(&u, t).unwrap();
                textbook.predict(&u, dt);
                assert_eq!(filter.time(), t, "event {i}: time after predict_to");
            }
            Event::Update { z } => {
                let got = filter.update(&sensor, &z).unwrap();
                let want = textbook.update(&z);
                check_innovation(i, &got, &want);
                assert_eq!(got.t, textbook.t);
                updates += 1;
            }
        }
        assert!((filter.time() - textbook.t).abs() <= 1e-12 * (1.0 + textbook.t));
        assert_close(
            format_args!("event {i}: x"),
            &filter.estimate(),
            &textbook.x,
            1e-10,
        );
        assert_close(
            format_args!("event {i}: P"),
            &filter.covariance(),
            &textbook.p,
            1e-10,
        );
    }
    updates
}

fn config(form: CovarianceUpdate) -> KalmanConfig {
    KalmanConfig::default().with_update(form)
}

/// Every propagator with the linear system it amounts to.
#[derive(Debug, Clone, Copy)]
enum Model {
    Discrete,
    EulerFirstOrder,
    /// `Φ = I + A + A²/2` and `Φ = exp(A)` with `A = FΔT`: equal to `I + FΔT` since `A² = 0`.
    Euler(Transition),
    Rk4ExactStep,
}

impl Model {
    fn kind(self) -> Kind {
        match self {
            Model::Discrete | Model::Rk4ExactStep => Kind::ZeroOrderHold,
            Model::EulerFirstOrder | Model::Euler(_) => Kind::Euler,
        }
    }
}

const MODELS: [Model; 5] = [
    Model::Discrete,
    Model::EulerFirstOrder,
    Model::Euler(Transition::SecondOrder),
    Model::Euler(Transition::Exponential),
    Model::Rk4ExactStep,
];
const FORMS: [CovarianceUpdate; 2] = [CovarianceUpdate::Joseph, CovarianceUpdate::Standard];
const SIGMA_POINTS: [SigmaPoints; 4] = [
    SigmaPoints::Merwe {
        alpha: 1.0,
        beta: 2.0,
        kappa: 0.0,
    },
    SigmaPoints::Merwe {
        alpha: 0.3,
        beta: 2.0,
        kappa: 1.0,
    },
    SigmaPoints::Julier { kappa: 1.0 },
    SigmaPoints::Cubature,
];

fn euler() -> Continuous<CvContinuous> {
    Continuous::new(CvContinuous)
        .with_integrator(Integrator::Euler)
        .with_transition(Transition::FirstOrder)
}

fn rk4_exact() -> Continuous<CvContinuous> {
    Continuous::new(CvContinuous).with_transition(Transition::ExactStep)
}

/// Runs the EKF, the ESKF (Euclidean space) and the UKF (every sigma-point rule) of
/// `model` against the textbook, in update form `form`.
fn check_all_engines(model: Model, noise: Noise, form: CovarianceUpdate, events: &[Event]) {
    let t0 = 0.0;
    let textbook = || Textbook {
        kind: model.kind(),
        noise,
        form,
        x: x0(),
        p: p0(),
        t: t0,
    };
    let pn = noise.framework();
    macro_rules! every_engine {
        ($propagator:expr) => {{
            let mut ekf = Kalman::ekf($propagator, Euclidean, x0(), p0(), pn.clone(), t0)
                .unwrap()
                .with_config(config(form))
                .unwrap();
            let updates = run_against_textbook(&mut ekf, &mut textbook(), events);
            assert!(updates >= 40, "{updates} updates");
            let mut eskf = Kalman::eskf($propagator, Euclidean, x0(), p0(), pn.clone(), t0)
                .unwrap()
                .with_config(config(form))
                .unwrap();
            run_against_textbook(&mut eskf, &mut textbook(), events);
            // The ESKF's own chart is the Euclidean tangent: the same covariance.
            assert_eq!(*eskf.chart_covariance(), eskf.covariance());
            // The UKF in the same update form (Joseph by default, the standard form too):
            // every sigma-point rule is exact on a linear model.
            for sigma_points in SIGMA_POINTS {
                let ukf_config = UkfConfig::default()
                    .with_sigma_points(sigma_points)
                    .with_kalman(config(form));
                let mut ukf = Ukf::new($propagator, Euclidean, x0(), p0(), pn.clone(), t0)
                    .unwrap()
                    .with_config(ukf_config)
                    .unwrap();
                run_against_textbook(&mut ukf, &mut textbook(), events);
                assert_eq!(ukf.repairs(), 0);
            }
        }};
    }
    match model {
        Model::Discrete => every_engine!(Discrete(CvPlane)),
        Model::EulerFirstOrder => every_engine!(euler()),
        Model::Euler(transition) => every_engine!(euler().with_transition(transition)),
        Model::Rk4ExactStep => every_engine!(rk4_exact()),
    }
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

#[test]
fn framework_process_noise_equals_textbook_q() {
    // From P = 0 one predict gives P = Q exactly.
    for model in MODELS {
        for noise in noises() {
            for dt in [0.01, 0.1, 0.7] {
                let pn = noise.framework();
                let z4 = Matrix4::zeros();
                let u = Vector2::new(0.3, -0.2);
                let q = match model {
                    Model::Discrete => {
                        let mut f =
                            Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), z4, pn, 0.0).unwrap();
                        f.predict(&u, dt).unwrap();
                        f.covariance()
                    }
                    Model::EulerFirstOrder => {
                        let mut f = Kalman::ekf(euler(), Euclidean, x0(), z4, pn, 0.0).unwrap();
                        f.predict(&u, dt).unwrap();
                        f.covariance()
                    }
                    Model::Euler(transition) => {
                        let euler = euler().with_transition(transition);
                        let mut f = Kalman::ekf(euler, Euclidean, x0(), z4, pn, 0.0).unwrap();
                        f.predict(&u, dt).unwrap();
                        f.covariance()
                    }
                    Model::Rk4ExactStep => {
                        let mut f = Kalman::ekf(rk4_exact(), Euclidean, x0(), z4, pn, 0.0).unwrap();
                        f.predict(&u, dt).unwrap();
                        f.covariance()
                    }
                };
                let want = noise.q(model.kind(), dt);
                assert!(
                    (q - want).amax() <= 1e-15 * (1.0 + want.amax()),
                    "{model:?} {noise:?} dt {dt}: Q\n{q}\nvs textbook\n{want}"
                );
            }
        }
    }
}

#[test]
fn from_inputs_is_g_w_gt_with_g_equal_b() {
    // The named constructors: from_inputs(W) gives Q = B W Bᵀ, additive(Q_c) gives Q_c ΔT.
    let dt = 0.25;
    let u = Vector2::zeros();
    let b = b_matrix(Kind::ZeroOrderHold, dt);
    let mut f = Kalman::ekf(
        Discrete(CvPlane),
        Euclidean,
        x0(),
        Matrix4::zeros(),
        ProcessNoise::from_inputs(w_matrix()),
        0.0,
    )
    .unwrap();
    f.predict(&u, dt).unwrap();
    assert!((f.covariance() - b * w_matrix() * b.transpose()).amax() < 1e-16);
    let mut f = Kalman::ekf(
        Discrete(CvPlane),
        Euclidean,
        x0(),
        Matrix4::zeros(),
        ProcessNoise::additive(qc_matrix()),
        0.0,
    )
    .unwrap();
    f.predict(&u, dt).unwrap();
    assert!((f.covariance() - qc_matrix() * dt).amax() < 1e-16);
}

#[test]
fn every_engine_equals_the_textbook_kalman_filter() {
    let events = synchronous_scenario(42);
    for model in MODELS {
        for noise in noises() {
            for form in FORMS {
                check_all_engines(model, noise, form, &events);
            }
        }
    }
}

#[test]
fn asynchronous_measurements_equal_textbook() {
    let events = asynchronous_scenario(7);
    let updates = events
        .iter()
        .filter(|e| matches!(e, Event::Update { .. }))
        .count();
    assert!(updates >= 30, "{updates} asynchronous updates");
    for model in MODELS {
        for form in FORMS {
            check_all_engines(model, noises()[2], form, &events);
        }
    }
}

#[test]
fn joseph_and_standard_forms_agree_on_a_linear_model() {
    // Both are exact for the optimal gain: they differ by round-off only.
    let events = synchronous_scenario(3);
    let run = |form| {
        let mut f = Kalman::ekf(
            Discrete(CvPlane),
            Euclidean,
            x0(),
            p0(),
            noises()[2].framework(),
            0.0,
        )
        .unwrap()
        .with_config(config(form))
        .unwrap();
        let mut tb = Textbook {
            kind: Kind::ZeroOrderHold,
            noise: noises()[2],
            form,
            x: x0(),
            p: p0(),
            t: 0.0,
        };
        run_against_textbook(&mut f, &mut tb, &events);
        (f.estimate(), f.covariance())
    };
    let (xj, pj) = run(CovarianceUpdate::Joseph);
    let (xs, ps) = run(CovarianceUpdate::Standard);
    assert!((xj - xs).amax() < 1e-9);
    assert!((pj - ps).amax() < 1e-9);
}

#[test]
fn zero_step_predict_changes_nothing() {
    let mut f = Kalman::ekf(
        Discrete(CvPlane),
        Euclidean,
        x0(),
        p0(),
        noises()[2].framework(),
        1.5,
    )
    .unwrap();
    f.predict(&Vector2::new(1.0, 1.0), 0.0).unwrap();
    f.predict_to(&Vector2::new(1.0, 1.0), 1.5).unwrap();
    assert_eq!(f.estimate(), x0());
    assert_eq!(f.covariance(), p0());
    assert_eq!(f.time(), 1.5);
}

/// One smoothed step of the textbook: time, `x_s`, `P_s`, and the filtered `P_f`.
type SmoothedStep = (f64, Vector4<f64>, Matrix4<f64>, Matrix4<f64>);

/// The plain RTS smoother over a textbook run: `G = P_f Fᵀ P_p⁻¹`,
/// `x_s = x_f + G (x_s⁺ − x_p)`, `P_s = P_f + G (P_s⁺ − P_p) Gᵀ`; each step with the
/// filtered covariance `P_f` it started from.
fn textbook_rts(kind: Kind, noise: Noise, events: &[Event]) -> Vec<SmoothedStep> {
    let mut tb = Textbook {
        kind,
        noise,
        form: CovarianceUpdate::Joseph,
        x: x0(),
        p: p0(),
        t: 0.0,
    };
    // (t0, x_f, P_f, F, x_p, P_p) per predict.
    let mut steps = Vec::new();
    for event in events {
        match *event {
            Event::Predict { u, dt } => {
                let (t0, xf, pf) = (tb.t, tb.x, tb.p);
                tb.predict(&u, dt);
                steps.push((t0, xf, pf, f_matrix(dt), tb.x, tb.p));
            }
            Event::PredictTo { .. } => unreachable!("synchronous scenario only"),
            Event::Update { z } => {
                tb.update(&z);
            }
        }
    }
    let mut out = vec![(tb.t, tb.x, tb.p, tb.p)];
    for (t0, xf, pf, f, xp, pp) in steps.into_iter().rev() {
        let (_, xs, ps, _) = *out.last().unwrap();
        let g = pf * f.transpose() * pp.try_inverse().unwrap();
        out.push((
            t0,
            xf + g * (xs - xp),
            pf + g * (ps - pp) * g.transpose(),
            pf,
        ));
    }
    out.reverse();
    out
}

#[test]
fn smoothers_equal_the_textbook_rts() {
    let events = synchronous_scenario(11);
    let sensor = PlanePosition { r: r_matrix() };
    let noise = noises()[2];
    let want = textbook_rts(Kind::ZeroOrderHold, noise, &events);
    let pn = noise.framework();
    let mut ekf = Kalman::ekf(Discrete(CvPlane), Euclidean, x0(), p0(), pn.clone(), 0.0).unwrap();
    let mut eskf = Kalman::eskf(Discrete(CvPlane), Euclidean, x0(), p0(), pn.clone(), 0.0).unwrap();
    let mut ukf = Ukf::new(Discrete(CvPlane), Euclidean, x0(), p0(), pn, 0.0).unwrap();
    ekf.record_history(true);
    eskf.record_history(true);
    ukf.record_history(true);
    for event in &events {
        match *event {
            Event::Predict { u, dt } => {
                ekf.predict(&u, dt).unwrap();
                eskf.predict(&u, dt).unwrap();
                ukf.predict(&u, dt).unwrap();
            }
            Event::PredictTo { .. } => unreachable!(),
            Event::Update { z } => {
                ekf.update(&sensor, &z).unwrap();
                eskf.update(&sensor, &z).unwrap();
                ukf.update(&sensor, &z).unwrap();
            }
        }
    }
    for (name, got) in [
        ("EKF", ekf.smooth().unwrap()),
        ("ESKF", eskf.smooth().unwrap()),
        ("UKF", ukf.smooth().unwrap()),
    ] {
        assert_eq!(got.len(), want.len(), "{name}");
        for (i, (g, (t, x, p, pf))) in got.iter().zip(&want).enumerate() {
            assert!((g.t - t).abs() < 1e-12, "{name} step {i}: t {} vs {t}", g.t);
            assert_close(format_args!("event {i}: {name} smoothed x"), &g.x, x, 1e-9);
            assert_close(format_args!("event {i}: {name} smoothed P"), &g.p, p, 1e-9);
            // Smoothing never loses information: P_f − P_s = G (P_p − P_s⁺) Gᵀ ⪰ 0, so
            // every diagonal entry of P_s is at most P_f's, and the difference has no
            // negative eigenvalue — to 1e-9 relative, the engines' agreement with the
            // textbook (at the last step P_s = P_f).
            let gain = pf - g.p;
            for k in 0..4 {
                assert!(
                    gain[(k, k)] >= -1e-9 * pf[(k, k)],
                    "{name} step {i}: P_s[{k}{k}] = {} above P_f's {}",
                    g.p[(k, k)],
                    pf[(k, k)]
                );
            }
            let lowest = gain.symmetric_eigenvalues().min();
            assert!(
                lowest >= -1e-12 * pf.norm(),
                "{name} step {i}: λ_min(P_f − P_s) = {lowest:e}"
            );
        }
        // The prior at the start is improved upon in every direction.
        let start = p0() - got[0].p;
        assert!(
            start.symmetric_eigenvalues().min() > 0.0,
            "{name}: P_s(0) not below P₀"
        );
    }
    // A filter that recorded nothing cannot smooth.
    let quiet = Kalman::ekf(
        Discrete(CvPlane),
        Euclidean,
        x0(),
        p0(),
        noise.framework(),
        0.0,
    )
    .unwrap();
    assert!(quiet.smooth().is_err());
}

#[test]
fn sigma_point_weights_sum_to_one() {
    for rule in SIGMA_POINTS {
        for d in [1usize, 4, 15] {
            let w = rule.weights(d).unwrap();
            let mean: f64 = w.mean.iter().sum();
            assert!((mean - 1.0).abs() < 1e-12, "{rule:?} D={d}: Σ w_m = {mean}");
            assert_eq!(w.mean.len(), if w.has_center { 2 * d + 1 } else { 2 * d });
        }
    }
    // Degenerate spreads are reported, not used.
    assert!(SigmaPoints::Julier { kappa: -20.0 }.weights(15).is_err());
}

#[test]
fn quaternion_mean_is_a_rotation_mean() {
    use fusekit::manifold::{quat_exp, quat_log, weighted_mean};
    use fusekit::QuaternionBlock;
    use nalgebra::Vector3;
    let space = QuaternionBlock::<0, 4, 3>;
    let about_z = |deg: f64| {
        let q = quat_exp(&Vector3::new(0.0, 0.0, deg.to_radians()));
        SVector::<f64, 4>::from_column_slice(q.as_slice())
    };
    // Rotations of 0°, 0° and 150° about z: the geodesic (Karcher) mean is 50°; averaging
    // components and renormalising would give 46.3°.
    let pts = [about_z(0.0), about_z(0.0), about_z(150.0)];
    let mean = weighted_mean(&space, &pts, &[1.0 / 3.0; 3]);
    let angle = quat_log(&nalgebra::Vector4::from_column_slice(mean.as_slice()))[2].to_degrees();
    assert!((angle - 50.0).abs() < 1e-9, "mean rotation {angle}°");
    assert!((mean.norm() - 1.0).abs() < 1e-15);
    // Sigma points symmetric about a rotation average back to it exactly.
    let centre =
        SVector::<f64, 4>::from_column_slice(quat_exp(&Vector3::new(0.4, -1.2, 2.0)).as_slice());
    let d = SVector::<f64, 3>::new(0.3, 0.2, -0.5);
    let sym = [
        fusekit::StateSpace::plus(&space, &centre, &d),
        fusekit::StateSpace::plus(&space, &centre, &(-d)),
    ];
    let m = weighted_mean(&space, &sym, &[0.5, 0.5]);
    assert!((m - centre).amax() < 1e-12, "{m} vs {centre}");
}
