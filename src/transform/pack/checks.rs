//! The manifest's structural checks, needing no runtime: graph roles, window arithmetic, ranges.

use super::manifest::{
    Dim, IterativeSpec, PackKind, PackManifest, Uncond, UnitSpec, VideoSpec, WindowSpec,
};

impl PackManifest {
    /// Structural checks that need no runtime: graph roles, window arithmetic, supported options.
    /// Version 2's text length and shipped tensors' shapes are in range.
    fn check_text_and_tensors(&self) -> std::result::Result<(), String> {
        if let Some(t) = &self.text {
            if !(1..=4096).contains(&t.length) {
                return Err(format!(
                    "text.length is {}; it must be between 1 and 4096",
                    t.length
                ));
            }
        }
        for (name, t) in &self.tensors {
            let n = t.shape.iter().try_fold(1usize, |a, &b| a.checked_mul(b));
            if t.shape.is_empty() || !n.is_some_and(|n| (1..=1 << 28).contains(&n)) {
                return Err(format!(
                    "tensor {name:?}: shape {:?} is empty or over 2^28 values",
                    t.shape
                ));
            }
        }
        Ok(())
    }

    pub fn check(&self) -> std::result::Result<(), String> {
        let need = |name: &str| {
            self.graphs
                .get(name)
                .ok_or_else(|| format!("a {:?} pack needs a graph named {name:?}", self.kind))
        };
        self.check_version()?;
        if self.video.is_empty() {
            return Err("the pack declares no video input".into());
        }
        self.check_text_and_tensors()?;
        if self.batch.max == 0 {
            return Err("batch.max must be at least 1".into());
        }
        if let Some(cpu) = self.batch.cpu.filter(|&c| c == 0 || c > self.batch.max) {
            return Err(format!(
                "batch.cpu is {cpu}; it must be between 1 and batch.max ({})",
                self.batch.max
            ));
        }
        if self.noise.distribution != "standard_normal" {
            return Err(format!(
                "noise distribution {:?} is not supported (standard_normal is)",
                self.noise.distribution
            ));
        }
        self.check_ranges()?;
        let sr = self.audio.sample_rate as u128;
        for v in &self.video {
            if v.layout != "NTCHW" {
                return Err(format!(
                    "video input {:?}: layout {:?} is not supported (NTCHW is)",
                    v.input, v.layout
                ));
            }
            if v.std.contains(&0.0) || v.size.contains(&0) || v.window_frames == 0 {
                return Err(format!(
                    "video input {:?}: zero std, size or window",
                    v.input
                ));
            }
            // window_frames / fps must be exactly window_samples / sample_rate.
            let lhs = v.window_frames as u128 * sr * v.fps.den() as u128;
            let rhs = self.audio.window_samples as u128 * v.fps.num() as u128;
            if lhs != rhs {
                return Err(format!(
                    "video input {:?}: {} frames at {} fps is not the audio window of {} samples at {} Hz",
                    v.input, v.window_frames, v.fps, self.audio.window_samples, sr
                ));
            }
        }
        if let Some(w) = &self.window {
            self.check_window(w)?;
        }
        let mut frame_inputs: Vec<&str> = self.video.iter().map(|v| v.input.as_str()).collect();
        frame_inputs.extend(self.conditioning.iter().map(|c| c.input.as_str()));
        match self.kind {
            PackKind::Oneshot => {
                let g = need("model")?;
                frame_inputs.push(&self.noise.input);
                expect_names("model", "inputs", g.inputs.keys(), &frame_inputs)?;
                expect_names("model", "outputs", g.outputs.keys(), &["audio"])?;
            }
            PackKind::Iterative => {
                let it = self
                    .iterative
                    .as_ref()
                    .ok_or("an iterative pack needs an `iterative` section")?;
                check_solver(it)?;
                if it.steps == 0 {
                    return Err("iterative.steps must be at least 1".into());
                }
                let conds: Vec<&str> = it.conditions.iter().map(String::as_str).collect();
                let features = self.check_encoders(it, &frame_inputs)?;
                for (name, unit) in &it.units {
                    self.check_unit(it, name, unit)?;
                }
                if let Some(c) = &it.conditioner {
                    let g = need(c)?;
                    expect_names(c, "inputs", g.inputs.keys(), &features)?;
                    expect_names(c, "outputs", g.outputs.keys(), &conds)?;
                } else if it.encoders.is_empty() {
                    expect_names(
                        "encoder",
                        "outputs",
                        need("encoder")?.outputs.keys(),
                        &conds,
                    )?;
                } else {
                    let mut have = features.clone();
                    have.sort_unstable();
                    let mut want = conds.clone();
                    want.sort_unstable();
                    if have != want {
                        return Err(format!("the encoders' outputs {have:?} are not the conditions {want:?} (a conditioner graph maps one to the other)"));
                    }
                }
                self.check_uncond(it, &features)?;
                let vel = need("velocity")?;
                let dec = need("decoder")?;
                let mut vel_in = vec![self.noise.input.as_str(), "t"];
                vel_in.extend(&conds);
                expect_names("velocity", "inputs", vel.inputs.keys(), &vel_in)?;
                expect_names(
                    "velocity",
                    "outputs",
                    vel.outputs.keys(),
                    &[it.model_output()],
                )?;
                expect_names(
                    "decoder",
                    "inputs",
                    dec.inputs.keys(),
                    &[self.noise.input.as_str()],
                )?;
                expect_names("decoder", "outputs", dec.outputs.keys(), &["audio"])?;
            }
        }
        Ok(())
    }

    /// The encoder graphs against the inputs: version 1's one `encoder` takes every frame
    /// input; version 2's take each a part of the video and text inputs, all of them used
    /// once. Returns the features they output, in order.
    fn check_encoders<'a>(
        &'a self,
        it: &'a IterativeSpec,
        frame_inputs: &[&'a str],
    ) -> std::result::Result<Vec<&'a str>, String> {
        let graph = |name: &str| {
            self.graphs.get(name).ok_or_else(|| {
                format!("iterative.encoders names {name:?}, which is no graph of the pack")
            })
        };
        if it.encoders.is_empty() {
            if self.text.is_some() {
                return Err(
                    "text conditioning needs iterative.encoders (a graph that reads the tokens)"
                        .into(),
                );
            }
            let g = graph("encoder")?;
            expect_names("encoder", "inputs", g.inputs.keys(), frame_inputs)?;
            return Ok(g.outputs.keys().map(String::as_str).collect());
        }
        let mut available: Vec<&str> = frame_inputs.to_vec();
        if let Some(t) = &self.text {
            available.push(&t.input);
        }
        let mut used: Vec<&str> = Vec::new();
        let mut features: Vec<&str> = Vec::new();
        for name in &it.encoders {
            let g = graph(name)?;
            for input in g.inputs.keys() {
                if !available.contains(&input.as_str()) {
                    return Err(format!("encoder {name:?} reads {input:?}, which is no video or text input of the pack (those are {available:?})"));
                }
                if used.contains(&input.as_str()) {
                    return Err(format!("input {input:?} is read by two encoders"));
                }
                used.push(input);
            }
            for out in g.outputs.keys() {
                if features.contains(&out.as_str()) {
                    return Err(format!("two encoders output {out:?}"));
                }
                features.push(out);
            }
        }
        if let Some(unused) = available.iter().find(|a| !used.contains(a)) {
            return Err(format!("no encoder reads input {unused:?}"));
        }
        Ok(features)
    }

    /// A unit encoder: one of the encoders, reading one video input as `[N, frames, 3, H, W]`
    /// and giving one `[N, k, D]` output. Frames past the window's last whole unit are not
    /// read, as MMAudio's `encode_video_with_sync` leaves them.
    fn check_unit(
        &self,
        it: &IterativeSpec,
        name: &str,
        unit: &UnitSpec,
    ) -> std::result::Result<(), String> {
        let at = format!("iterative.units.{name}");
        if !it.encoders.iter().any(|e| e == name) {
            return Err(format!("{at}: {name:?} is not one of iterative.encoders"));
        }
        if self.window.is_some() {
            return Err(format!(
                "{at}: unit encoders with dynamic windows are not supported"
            ));
        }
        let g = &self.graphs[name];
        let (Some((input, spec)), 1, 1) = (g.inputs.iter().next(), g.inputs.len(), g.outputs.len())
        else {
            return Err(format!(
                "{at}: a unit encoder reads one video input and gives one output"
            ));
        };
        let Some(v) = self.video.iter().find(|v| &v.input == input) else {
            return Err(format!(
                "{at}: its input {input:?} is no video input of the pack"
            ));
        };
        let frames = v.window_frames;
        if !(1..=frames).contains(&unit.frames)
            || !(1..=frames).contains(&unit.stride)
            || !(1..=4096).contains(&unit.chunk)
        {
            return Err(format!(
                "{at}: frames {} and stride {} must be 1 to the window's {frames}, chunk {} 1 to 4096",
                unit.frames, unit.stride, unit.chunk
            ));
        }
        let fixed = |d: &Dim, want: usize| matches!(d, Dim::Fixed(n) if *n == want as i64);
        let [h, w] = v.size;
        let fits = spec.shape.len() == 5
            && fixed(&spec.shape[1], unit.frames)
            && fixed(&spec.shape[2], 3)
            && fixed(&spec.shape[3], h as usize)
            && fixed(&spec.shape[4], w as usize);
        if !fits {
            return Err(format!(
                "{at}: {input:?} is {:?}; a unit of this input is [N, {}, 3, {h}, {w}]",
                spec.shape, unit.frames
            ));
        }
        let Some((out, out_spec)) = g.outputs.iter().next().filter(|(_, o)| o.shape.len() == 3)
        else {
            return Err(format!("{at}: its output must be [N, k, D]"));
        };
        // The window's feature, as the conditioner reads it: its units' rows back to back.
        let units = (frames - unit.frames) / unit.stride + 1;
        let reader = it
            .conditioner
            .as_ref()
            .and_then(|c| self.graphs.get(c))
            .and_then(|c| c.inputs.get(out));
        if let (Some(r), Dim::Fixed(k)) = (reader, &out_spec.shape[1]) {
            let want = *k * units as i64;
            if r.shape.len() != 3 || !matches!(r.shape[1], Dim::Fixed(n) if n == want) {
                return Err(format!(
                    "{at}: {units} units of {k} rows make [B, {want}, D], but the conditioner reads {out:?} as {:?}",
                    r.shape
                ));
            }
        }
        Ok(())
    }

    /// The unconditional pass: version 1's zeros, or pack tensors standing in for features.
    fn check_uncond(
        &self,
        it: &IterativeSpec,
        features: &[&str],
    ) -> std::result::Result<(), String> {
        match &it.uncond {
            Uncond::Named(n) if n == "zeros" => Ok(()),
            Uncond::Named(n) => Err(format!(
                "uncond {n:?} is not supported (zeros, or {{\"features\": ...}} naming pack tensors)"
            )),
            Uncond::Features { features: map } => {
                if it.conditioner.is_none() {
                    return Err("uncond features need a conditioner graph to turn them into conditions".into());
                }
                for f in features {
                    let Some(t) = map.get(*f) else {
                        return Err(format!("uncond.features has no tensor for feature {f:?}"));
                    };
                    if !self.tensors.contains_key(t) {
                        return Err(format!("uncond.features names tensor {t:?}, which the pack does not ship"));
                    }
                }
                if let Some(extra) = map.keys().find(|k| !features.contains(&k.as_str())) {
                    return Err(format!("uncond.features names {extra:?}, which no encoder outputs"));
                }
                Ok(())
            }
        }
    }

    /// What only a version-2 pack may declare.
    pub(super) fn check_version(&self) -> std::result::Result<(), String> {
        if self.format_version >= 2 {
            return Ok(());
        }
        let it = self.iterative.as_ref();
        let v2 = [
            ("model", self.model.is_some()),
            ("text", self.text.is_some()),
            ("tensors", !self.tensors.is_empty()),
            (
                "iterative.encoders",
                it.is_some_and(|i| !i.encoders.is_empty()),
            ),
            (
                "iterative.conditioner",
                it.is_some_and(|i| i.conditioner.is_some()),
            ),
            (
                "iterative.uncond features",
                it.is_some_and(|i| matches!(i.uncond, Uncond::Features { .. })),
            ),
            (
                "graphs' external_data",
                self.graphs.values().any(|g| g.external_data.is_some()),
            ),
        ];
        match v2.iter().find(|(_, present)| *present) {
            Some((what, _)) => Err(format!("{what} needs format_version 2 (this pack says 1)")),
            None => Ok(()),
        }
    }

    /// Every size the runtime multiplies or divides by, in range and with products that
    /// fit, each refusal naming its field: a zero would divide by zero or make empty chunks
    /// (a panic), a huge value an allocation that aborts the process.
    fn check_ranges(&self) -> std::result::Result<(), String> {
        let range = |field: &str, v: u64, lo: u64, hi: u64| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{field} is {v}; it must be between {lo} and {hi}"))
            }
        };
        range(
            "audio.sample_rate",
            u64::from(self.audio.sample_rate),
            1_000,
            384_000,
        )?;
        // A minute of model audio per window is far more than any V2A model's clip.
        let max_window = 60 * u64::from(self.audio.sample_rate);
        range(
            "audio.window_samples",
            self.audio.window_samples as u64,
            1,
            max_window,
        )?;
        range(
            "audio.output_delay_samples",
            self.audio.output_delay_samples as u64,
            0,
            self.audio.window_samples as u64 - 1,
        )?;
        range("batch.max", self.batch.max as u64, 1, 1024)?;
        // One window of one batch's frames for one input, in floats: at most 1 Gi.
        const MAX_ELEMENTS: u64 = 1 << 30;
        for (i, v) in self.video.iter().enumerate() {
            check_video_ranges(
                &format!("video[{i}]"),
                v,
                self.batch.max as u64,
                MAX_ELEMENTS,
            )?;
        }
        if let Some(it) = &self.iterative {
            let product = it
                .latent_shape
                .iter()
                .try_fold(1u64, |a, &b| a.checked_mul(b as u64));
            match product {
                _ if it.latent_shape.is_empty() => {
                    return Err("iterative.latent_shape is empty".into())
                }
                _ if it.latent_shape.contains(&0) => {
                    return Err(format!(
                        "iterative.latent_shape {:?} has a zero dimension",
                        it.latent_shape
                    ))
                }
                Some(n) if n <= MAX_ELEMENTS => {}
                _ => {
                    return Err(format!(
                        "iterative.latent_shape {:?} is over {MAX_ELEMENTS} values",
                        it.latent_shape
                    ))
                }
            }
            if !(1..=10_000).contains(&it.steps) {
                return Err(format!(
                    "iterative.steps is {}; it must be between 1 and 10000",
                    it.steps
                ));
            }
        }
        Ok(())
    }

    /// The `window` block against the video inputs and the audio: granules of whole frames
    /// of every input, bounds that are granules, the longest window the fixed one.
    fn check_window(&self, w: &WindowSpec) -> std::result::Result<(), String> {
        let v0 = &self.video[0];
        let sr = u128::from(self.audio.sample_rate);
        if w.granule_frames == 0 || w.min_frames == 0 {
            return Err("window: granule_frames and min_frames must be at least 1".into());
        }
        if w.max_frames != v0.window_frames {
            return Err(format!(
                "window.max_frames is {}, but video input {:?} has window_frames {}",
                w.max_frames, v0.input, v0.window_frames
            ));
        }
        if w.context_frames >= w.max_frames {
            return Err(format!(
                "window.context_frames {} must be fewer than max_frames {}",
                w.context_frames, w.max_frames
            ));
        }
        if !w.min_frames.is_multiple_of(w.granule_frames)
            || !w.max_frames.is_multiple_of(w.granule_frames)
            || w.min_frames > w.max_frames
        {
            return Err(format!(
                "window: min_frames {} and max_frames {} must be multiples of granule_frames {} with min <= max",
                w.min_frames, w.max_frames, w.granule_frames
            ));
        }
        // granule_frames / fps must be exactly granule_samples / sample_rate, and a whole
        // number of frames of every other input.
        for v in &self.video {
            let frames = w.granule_samples as u128 * v.fps.num() as u128;
            let per = sr * v.fps.den() as u128;
            let expect = if std::ptr::eq(v, v0) {
                Some(w.granule_frames as u128)
            } else {
                None
            };
            if !frames.is_multiple_of(per) || expect.is_some_and(|e| e != frames / per) {
                return Err(format!(
                    "window: a granule of {} samples at {} Hz is not {} whole frames of video input {:?} at {} fps",
                    w.granule_samples,
                    sr,
                    expect.map_or("a number of".to_string(), |e| e.to_string()),
                    v.input,
                    v.fps
                ));
            }
        }
        if let Some(it) = &self.iterative {
            let latent: usize = it.latent_shape.iter().product();
            let per_granule = latent as u128 * w.granule_samples as u128;
            if !per_granule.is_multiple_of(self.audio.window_samples as u128) {
                return Err(format!(
                    "window: the latent of {latent} values per {} samples has no whole number of values per granule",
                    self.audio.window_samples
                ));
            }
        }
        Ok(())
    }
}

fn expect_names<'a>(
    graph: &str,
    what: &str,
    have: impl Iterator<Item = &'a String>,
    want: &[&str],
) -> std::result::Result<(), String> {
    let mut have: Vec<&str> = have.map(String::as_str).collect();
    let mut want: Vec<&str> = want.to_vec();
    have.sort_unstable();
    want.sort_unstable();
    want.dedup();
    if have != want {
        return Err(format!(
            "graph {graph:?} declares {what} {have:?}, but this pack kind needs {want:?}"
        ));
    }
    Ok(())
}

/// A video input's sizes in range, each refusal naming `field`: sides of 1 to 4096, 1 to
/// 100 000 frames a window, and sides x 3 x frames x `batch` at most `max_values` floats.
pub fn check_video_ranges(
    field: &str,
    v: &VideoSpec,
    batch: u64,
    max_values: u64,
) -> std::result::Result<(), String> {
    let range = |what: &str, x: u64, lo: u64, hi: u64| {
        if (lo..=hi).contains(&x) {
            Ok(())
        } else {
            Err(format!(
                "{field}.{what} is {x}; it must be between {lo} and {hi}"
            ))
        }
    };
    range("size[0]", u64::from(v.size[0]), 1, 4096)?;
    range("size[1]", u64::from(v.size[1]), 1, 4096)?;
    range("window_frames", v.window_frames as u64, 1, 100_000)?;
    let values = [
        u64::from(v.size[0]),
        u64::from(v.size[1]),
        3,
        v.window_frames as u64,
        batch.max(1),
    ]
    .iter()
    .try_fold(1u64, |a, &b| a.checked_mul(b))
    .filter(|&n| n <= max_values);
    if values.is_none() {
        return Err(format!(
            "{field}: size {:?} x 3 x window_frames {} x batch {batch} is over {max_values} values per run",
            v.size, v.window_frames
        ));
    }
    Ok(())
}

/// The solver against its schedule: flow matching has none, diffusion needs one it can use.
fn check_solver(it: &super::manifest::IterativeSpec) -> Result<(), String> {
    use super::manifest::SOLVERS;
    match (it.solver.as_str(), &it.diffusion) {
        ("euler", None) => Ok(()),
        ("euler", Some(_)) => {
            Err("solver euler takes no `diffusion` schedule (dpm_solver++_2m does)".into())
        }
        ("dpm_solver++_2m", None) => {
            Err("solver dpm_solver++_2m needs a `diffusion` schedule".into())
        }
        ("dpm_solver++_2m", Some(d)) => {
            if d.schedule != "scaled_linear" {
                return Err(format!(
                    "diffusion.schedule {:?} is not supported (scaled_linear is)",
                    d.schedule
                ));
            }
            if d.prediction != "epsilon" {
                return Err(format!(
                    "diffusion.prediction {:?} is not supported (epsilon is)",
                    d.prediction
                ));
            }
            let betas_ok = d.beta_start.is_finite()
                && d.beta_end.is_finite()
                && 0.0 < d.beta_start
                && d.beta_start < d.beta_end
                && d.beta_end < 1.0;
            if !betas_ok {
                return Err(format!(
                    "diffusion betas {} to {} must rise within (0, 1)",
                    d.beta_start, d.beta_end
                ));
            }
            if !(2..=100_000).contains(&d.train_steps) {
                return Err(format!(
                    "diffusion.train_steps {} must be from 2 to 100000",
                    d.train_steps
                ));
            }
            if it.steps > d.train_steps {
                return Err(format!(
                    "iterative.steps {} exceeds the {} training steps",
                    it.steps, d.train_steps
                ));
            }
            Ok(())
        }
        (other, _) => Err(format!(
            "solver {other:?} is not supported ({})",
            SOLVERS.join(", ")
        )),
    }
}
