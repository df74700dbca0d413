//! The diffusion sampler of a pack that declares one (Diff-Foley's): the discrete VP noise
//! schedule of a latent diffusion model and multistep DPM-Solver++ of order 2, as
//! `dpm_solver.py` (DPM-Solver v1, `predict_x0=True`, `method="multistep"`, `order=2`,
//! `skip_type="time_uniform"`, `lower_order_final=True`) computes them.

/// The noise schedule of a discrete-time DPM trained with `train_steps` steps, its betas
/// "linear" in LDM's sense: `linspace(sqrt(beta_start), sqrt(beta_end), N)^2`.
#[derive(Debug, Clone)]
pub struct Schedule {
    /// `t_i = (i + 1) / N` and `log(alpha_t) = 0.5 * log(alphas_cumprod[i])`, the keypoints
    /// the continuous time is interpolated between.
    t: Vec<f64>,
    log_alpha: Vec<f64>,
}

impl Schedule {
    pub fn scaled_linear(beta_start: f64, beta_end: f64, train_steps: usize) -> Schedule {
        let n = train_steps.max(2);
        let (a, b) = (beta_start.sqrt(), beta_end.sqrt());
        let mut cumprod = 1.0f64;
        let mut log_alpha = Vec::with_capacity(n);
        for i in 0..n {
            let beta = (a + (b - a) * i as f64 / (n - 1) as f64).powi(2);
            cumprod *= 1.0 - beta;
            // The reference registers alphas_cumprod as float32 before taking the log.
            log_alpha.push(0.5 * f64::from(cumprod as f32).ln());
        }
        let t = (1..=n).map(|i| i as f64 / n as f64).collect();
        Schedule { t, log_alpha }
    }

    pub fn total(&self) -> usize {
        self.t.len()
    }

    /// log(alpha_t), piecewise linear in t (extended linearly past the ends).
    pub fn log_alpha(&self, t: f64) -> f64 {
        let k = self.t.len();
        let i = match self.t.partition_point(|&x| x < t) {
            0 => 0,
            j if j >= k => k - 2,
            j => j - 1,
        };
        let (x0, x1, y0, y1) = (
            self.t[i],
            self.t[i + 1],
            self.log_alpha[i],
            self.log_alpha[i + 1],
        );
        y0 + (t - x0) * (y1 - y0) / (x1 - x0)
    }

    pub fn alpha(&self, t: f64) -> f64 {
        self.log_alpha(t).exp()
    }

    pub fn sigma(&self, t: f64) -> f64 {
        (1.0 - (2.0 * self.log_alpha(t)).exp()).sqrt()
    }

    /// Half the log signal-to-noise ratio, log(alpha_t / sigma_t).
    pub fn lambda(&self, t: f64) -> f64 {
        let la = self.log_alpha(t);
        la - 0.5 * (1.0 - (2.0 * la).exp()).ln()
    }

    /// The time the noise-prediction graph is given for continuous time t: the discrete
    /// step index, `(t - 1/N) * 1000`.
    pub fn model_time(&self, t: f64) -> f64 {
        (t - 1.0 / self.total() as f64) * 1000.0
    }

    /// `steps + 1` times from 1 to 1/N, uniform in t.
    pub fn time_steps(&self, steps: usize) -> Vec<f64> {
        let (t_t, t_0) = (1.0, 1.0 / self.total() as f64);
        (0..=steps)
            .map(|i| t_t + (t_0 - t_t) * i as f64 / steps.max(1) as f64)
            .collect()
    }
}

/// Samples from noise `x` with `steps` model evaluations. `noise_at(x, t_model)` is the
/// guided noise prediction at the graph's time; its error ends the run.
pub fn dpm_solver_pp_2m<E>(
    schedule: &Schedule,
    mut x: Vec<f32>,
    steps: usize,
    mut noise_at: impl FnMut(&[f32], f32) -> Result<Vec<f32>, E>,
) -> Result<Vec<f32>, E> {
    let ts = schedule.time_steps(steps);
    // The data prediction x0 = (x - sigma_t eps) / alpha_t the solver steps with.
    let mut data_at = |x: &[f32], t: f64| -> Result<Vec<f32>, E> {
        let eps = noise_at(x, schedule.model_time(t) as f32)?;
        let (a, s) = (schedule.alpha(t) as f32, schedule.sigma(t) as f32);
        Ok(x.iter()
            .zip(&eps)
            .map(|(&xi, &e)| (xi - s * e) / a)
            .collect())
    };
    let mut prev: Vec<(f64, Vec<f32>)> = vec![(ts[0], data_at(&x, ts[0])?)];
    for (step, &t) in ts.iter().enumerate().skip(1) {
        // First order to start; the last steps of a short run too (lower_order_final).
        let order = if step == 1 || (steps < 15 && steps + 1 - step < 2) {
            1
        } else {
            2
        };
        x = if order == 1 {
            let (s, m) = prev.last().expect("a model value");
            first_update(schedule, &x, *s, t, m)
        } else {
            let (t1, m1) = &prev[prev.len() - 2];
            let (t0, m0) = &prev[prev.len() - 1];
            second_update(schedule, &x, (*t1, m1), (*t0, m0), t)
        };
        if step < steps {
            let m = data_at(&x, t)?;
            prev.push((t, m));
            if prev.len() > 2 {
                prev.remove(0);
            }
        }
    }
    Ok(x)
}

/// DPM-Solver++ 1 (DDIM in data prediction) from `s` to `t`.
fn first_update(ns: &Schedule, x: &[f32], s: f64, t: f64, m: &[f32]) -> Vec<f32> {
    let h = ns.lambda(t) - ns.lambda(s);
    let ratio = (ns.sigma(t) / ns.sigma(s)) as f32;
    let k = (ns.alpha(t) * (-h).exp_m1()) as f32;
    x.iter()
        .zip(m)
        .map(|(&xi, &mi)| ratio * xi - k * mi)
        .collect()
}

/// Multistep DPM-Solver++ 2 ("dpm_solver" type) from `t0` to `t`, with the model values at
/// `t1` and `t0`.
fn second_update(
    ns: &Schedule,
    x: &[f32],
    (t1, m1): (f64, &[f32]),
    (t0, m0): (f64, &[f32]),
    t: f64,
) -> Vec<f32> {
    let (l1, l0, lt) = (ns.lambda(t1), ns.lambda(t0), ns.lambda(t));
    let (h0, h) = (l0 - l1, lt - l0);
    let r0 = h0 / h;
    let ratio = (ns.sigma(t) / ns.sigma(t0)) as f32;
    let k = (ns.alpha(t) * ((-h).exp() - 1.0)) as f32;
    let inv_r0 = (1.0 / r0) as f32;
    x.iter()
        .zip(m0.iter().zip(m1))
        .map(|(&xi, (&a, &b))| {
            let d1 = inv_r0 * (a - b);
            ratio * xi - k * a - 0.5 * k * d1
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Diff-Foley's schedule (Stage2_LDM.yaml: linear_start 0.00085, linear_end 0.012, 1000).
    fn diff_foley() -> Schedule {
        Schedule::scaled_linear(0.00085, 0.012, 1000)
    }

    /// The exact noise prediction for data x0 ~ N(0, v I): E[eps | x_t] = sigma x / (alpha^2 v
    /// + sigma^2), at the continuous time the graph time stands for.
    fn gaussian(ns: &Schedule, v: f64) -> impl FnMut(&[f32], f32) -> Result<Vec<f32>, ()> + '_ {
        move |x: &[f32], tm: f32| {
            let t = f64::from(tm) / 1000.0 + 1.0 / ns.total() as f64;
            let (a, s) = (ns.alpha(t), ns.sigma(t));
            let c = (s / (a * a * v + s * s)) as f32;
            Ok(x.iter().map(|&xi| c * xi).collect())
        }
    }

    /// The probability-flow ODE's exact end for that data: x / sqrt(alpha^2 v + sigma^2) is
    /// constant along it.
    fn exact(ns: &Schedule, x: f32, v: f64) -> f32 {
        let scale = |t: f64| (ns.alpha(t).powi(2) * v + ns.sigma(t).powi(2)).sqrt();
        let (t_t, t_0) = (1.0, 1.0 / ns.total() as f64);
        (f64::from(x) * scale(t_0) / scale(t_t)) as f32
    }

    #[test]
    fn the_sampler_equals_diff_foleys_own_dpm_solver_with_guidance() {
        // pipelines/diff_foley/sampler_reference.py ran Diff-Foley's dpm_solver.py, as its
        // DPMSolverSampler calls it, on the Gaussian model with CFG 4.5 between two variances.
        let r: serde_json::Value = serde_json::from_str(include_str!(
            "../../../tests/data/diff_foley_dpm_reference.json"
        ))
        .unwrap();
        let f = |k: &str| r[k].as_f64().unwrap();
        let (vc, vu, scale) = (f("v_cond"), f("v_uncond"), f("cfg_scale") as f32);
        let x: Vec<f32> = r["x"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let ns = diff_foley();
        for run in r["runs"].as_array().unwrap() {
            let steps = run["steps"].as_u64().unwrap() as usize;
            let want: Vec<f32> = run["x0"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            let (mut c, mut u) = (gaussian(&ns, vc), gaussian(&ns, vu));
            let got = dpm_solver_pp_2m(&ns, x.clone(), steps, |x: &[f32], t: f32| {
                let (ec, eu) = (c(x, t)?, u(x, t)?);
                // The guidance rule of Diff-Foley's model_wrapper: u + s (c - u).
                Ok::<_, ()>(
                    eu.iter()
                        .zip(&ec)
                        .map(|(&a, &b)| a + scale * (b - a))
                        .collect(),
                )
            })
            .unwrap();
            let peak = want.iter().fold(0f32, |m, v| m.max(v.abs()));
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs())
                .fold(0f32, f32::max);
            assert!(
                worst <= 1e-5 * peak.max(1e-3),
                "{steps} steps: {worst} of {peak}"
            );
        }
    }

    #[test]
    fn the_schedule_is_ldms() {
        let ns = diff_foley();
        // alphas_cumprod[0] = 1 - 0.00085, and the last one as LDM's float64 cumprod gives it.
        assert!((ns.alpha(1e-3).powi(2) - (1.0 - 0.00085)).abs() < 1e-7);
        let last = (0..1000).fold(1.0f64, |c, i| {
            let b = (0.00085f64.sqrt() + (0.012f64.sqrt() - 0.00085f64.sqrt()) * i as f64 / 999.0)
                .powi(2);
            c * (1.0 - b)
        });
        assert!((ns.alpha(1.0).powi(2) - last).abs() < 1e-8, "{last}");
        assert!((ns.model_time(1.0) - 999.0).abs() < 1e-9);
        assert!(ns.time_steps(25).windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn dpm_solver_pp_2m_converges_to_the_exact_gaussian_flow() {
        // The schedule's keypoints are joined by straight lines, so the flow has kinks and
        // the error falls about as 1/steps: 25 steps are 10% off on this model (Diff-Foley's
        // own solver gives the same, 0.5529 against 0.5015 for x = 1), 400 steps 0.2%.
        let ns = diff_foley();
        let v = 0.25;
        let x: Vec<f32> = (0..64)
            .map(|i| ((i * 37 % 64) as f32 / 32.0) - 1.0)
            .collect();
        let want: Vec<f32> = x.iter().map(|&xi| exact(&ns, xi, v)).collect();
        let err = |steps: usize| {
            let got = dpm_solver_pp_2m(&ns, x.clone(), steps, gaussian(&ns, v)).unwrap();
            got.iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs())
                .fold(0f32, f32::max)
        };
        let (e25, e100, e400) = (err(25), err(100), err(400));
        assert!(e400 < 3e-3, "400 steps: {e400}");
        assert!(e100 < e25 / 3.0 && e400 < e100 / 2.0, "{e25} {e100} {e400}");
        // x = 1 at 25 steps, as Diff-Foley's solver gives it.
        let one = dpm_solver_pp_2m(&ns, vec![1.0], 25, gaussian(&ns, v)).unwrap()[0];
        assert!((one - 0.552_894_8).abs() < 1e-5, "{one}");
    }
}
