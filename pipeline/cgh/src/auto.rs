//! `method = "auto"`: the fastest method whose error on the scene at hand stays within a budget
//! on what the viewer sees, chosen from measurements the engine takes itself - at the first
//! hologram, and again every `auto_refresh_s` while it runs.
//!
//! **Error.** The PSNR of the numerical reconstruction of a candidate's field against the
//! reconstruction of the f64 direct sum of the same points (the Fresnel model of paper eq. 8 in
//! the Nyquist zone: the band-limited field the panel can show), both reconstructed by the
//! angular spectrum at the points' mean depth. It is measured on probes: [`PROBE_CROPS`] square
//! crops of the hologram, each as wide as the widest point zone ([`PROBE_PX`] to
//! [`MAX_PROBE_PX`] pixels a side) at a uniformly random place, lit by every point whose zone
//! reaches it; the PSNR takes the crops' pooled mean squared error and their brightest exact
//! pixel. Every wavelength is probed at the first round, then one in turn per round; a
//! candidate's error is its worst wavelength's latest.
//!
//! **Time.** Each candidate within the budget computes one live hologram, timed (a trial: its
//! hologram is shown, as it is within the budget); the fastest then computes the holograms, its
//! time followed frame by frame. After a later measurement a candidate that could not win
//! (measured at more than twice the best time) is tried again only when the points changed by
//! more than a quarter since, or every fifth measurement.
//!
//! The measurements run on a thread of their own on a copy of the points, so a hologram never
//! waits for one; until the first is in, the fast direct sum computes (it is within any
//! budget). The zone is not a knob: against the band-limited field the full zone only adds the
//! aliased light the Nyquist zone leaves out, at a higher cost, so it can never be the fastest
//! within a budget. A measurement and a trial make engines (and their buffers); between them a
//! hologram allocates nothing.

use std::time::{Duration, Instant};

use holorig_core::rng::Rng;

use crate::{
    CghEngine, CghError, CghPoint, CghStats, Complex32, EngineFactory, EngineSettings,
    HologramGeometry, Method, Model, Reconstructor, ReferenceCgh, Wave, Zone,
};

/// The smallest side of the square crop the errors are measured on, pixels.
pub const PROBE_PX: u32 = 128;

/// Crops per probed wave, each at a uniformly random place: their pooled squared error
/// estimates the whole hologram's mean, dark regions included.
pub const PROBE_CROPS: usize = 2;

/// The largest crop side, pixels (the cost of the f64 sum over it grows as its square).
pub const MAX_PROBE_PX: u32 = 512;

/// The default budget: PSNR of the reconstruction against the exact field's, dB.
pub const DEFAULT_MIN_PSNR_DB: f64 = 40.0;

/// The default time between measurement rounds, seconds.
pub const DEFAULT_REFRESH_S: f64 = 20.0;

/// Rounds after which every candidate within the budget is timed again.
const RETIME_ROUNDS: u64 = 5;

/// The candidates `auto` chooses among, in this build: the direct sums and each approximation
/// at a range of its knob.
pub fn auto_candidates() -> Vec<EngineSettings> {
    let base = EngineSettings {
        zone: Zone::Nyquist,
        ..EngineSettings::default()
    };
    let mut out = vec![EngineSettings {
        method: Method::Fast,
        ..base
    }];
    if Method::Gemm.built() {
        out.push(EngineSettings {
            method: Method::Gemm,
            ..base
        });
    }
    for d_mm in [0.5, 2.0] {
        out.push(EngineSettings {
            method: Method::Wrp,
            wrp_distance_m: d_mm * 1e-3,
            ..base
        });
    }
    for layers in [8, 32] {
        out.push(EngineSettings {
            method: Method::Layers,
            layers,
            ..base
        });
    }
    out
}

/// What `auto` computes with now, and why.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoChoice {
    /// The method and knobs chosen.
    pub settings: EngineSettings,
    /// Its measured PSNR at the last round (worst wavelength), dB.
    pub psnr_db: f64,
    /// Its time for one hologram (all wavelengths), seconds: measured at the last round, then
    /// followed frame by frame.
    pub seconds: f64,
    /// Whether it met the budget (when none does, the most accurate candidate is chosen).
    pub within_budget: bool,
    /// Measurement rounds so far.
    pub rounds: u64,
    /// Times the settled choice (once every trial was timed) changed.
    pub switches: u64,
    /// No measurement runs and every candidate within the budget has been timed.
    pub settled: bool,
}

/// One candidate: its settings and what was measured of it.
struct Candidate {
    settings: EngineSettings,
    /// The worst wave's latest PSNR, dB (NaN before the first measurement).
    psnr_db: f64,
    /// Per wave, its latest measured PSNR, dB.
    wave_psnr_db: Vec<f64>,
    /// Its time for one hologram, seconds.
    seconds: Option<f64>,
    /// The points of the hologram it was timed on, and the round.
    timed_points: usize,
    timed_round: u64,
}

/// The probe's geometry, points and buffers.
struct Probe {
    /// The whole hologram's.
    full: HologramGeometry,
    /// The crop's (changes with the scene's depth).
    geometry: HologramGeometry,
    points: Vec<CghPoint>,
    reference: ReferenceCgh,
    recon: Option<Reconstructor>,
    /// The reference field rounded to f32, then each candidate's field.
    field: Vec<Complex32>,
    /// A candidate computes on the crop widened by `margin` pixels each side, so that every
    /// point reaching the crop lies on its grid as on the whole hologram (WRP and layers carry
    /// light sideways from their grid only); the crop is then cut out.
    extended: HologramGeometry,
    margin: usize,
    extended_field: Vec<Complex32>,
    reference_intensity: Vec<f32>,
    intensity: Vec<f32>,
    /// Depth the probe is reconstructed at, metres.
    depth_m: f64,
}

impl Probe {
    fn new(full: &HologramGeometry) -> Self {
        Self {
            full: *full,
            geometry: *full,
            points: Vec::new(),
            reference: ReferenceCgh::new(),
            recon: None,
            field: Vec::new(),
            extended: *full,
            margin: 0,
            extended_field: Vec::new(),
            reference_intensity: Vec::new(),
            intensity: Vec::new(),
            depth_m: 0.0,
        }
    }

    /// Draws a crop at a uniformly random place on the hologram and reconstructs the exact
    /// field there; false when no point lights it.
    fn prepare(
        &mut self,
        points: &[CghPoint],
        wavelength_m: f64,
        rng: &mut Rng,
    ) -> Result<bool, CghError> {
        self.points.clear();
        if points.is_empty() {
            return Ok(false);
        }
        let pitch = self.full.pitch_m;
        let sine = wavelength_m / (2.0 * pitch);
        let slope = sine / (1.0 - sine * sine).max(1e-12).sqrt();
        // The crop spans the widest zone, so that a point focuses through as much of its
        // zone as on the whole hologram (a smaller aperture would dim every focus against the
        // error and read worse than the hologram is).
        let reach_px = points.iter().fold(0.0f64, |m, p| m.max(p.z_m.abs())) * slope / pitch;
        let side = ((2.0 * reach_px).ceil() as u32).clamp(PROBE_PX, MAX_PROBE_PX);
        self.geometry = HologramGeometry {
            width: side.min(self.full.width),
            height: side.min(self.full.height),
            pitch_m: pitch,
        };
        let g = self.geometry;
        self.margin = reach_px.ceil() as usize + 1;
        let m = self.margin as u32;
        self.extended = HologramGeometry {
            width: g.width + 2 * m,
            height: g.height + 2 * m,
            pitch_m: pitch,
        };
        let free = |full: u32, crop: u32| 0.5 * f64::from(full - crop) * pitch;
        let (fx, fy) = (
            free(self.full.width, g.width),
            free(self.full.height, g.height),
        );
        let centre = (rng.range(-fx, fx), rng.range(-fy, fy));
        if self.recon.as_ref().is_none_or(|r| *r.geometry() != g) {
            self.recon = Some(Reconstructor::new(&g, 2));
        }
        // Every point whose Nyquist zone reaches the crop: the others add nothing to the
        // exact field there. Not a sample: the error per pixel grows with the points that
        // overlap there, so a thinned scene would look better than it is.
        let half = |n: u32| 0.5 * f64::from(n) * pitch;
        let (hx, hy) = (half(g.width), half(g.height));
        for p in points {
            let reach = p.z_m.abs() * slope + pitch;
            let (dx, dy) = (p.x_m - centre.0, p.y_m - centre.1);
            if dx.abs() <= hx + reach && dy.abs() <= hy + reach {
                self.points.push(CghPoint {
                    x_m: dx,
                    y_m: dy,
                    ..*p
                });
            }
        }
        if self.points.is_empty() {
            return Ok(false);
        }
        // The focus of the whole scene, the same for every crop of a round.
        self.depth_m = points.iter().map(|p| p.z_m).sum::<f64>() / points.len() as f64;
        self.field.resize(g.pixels(), Complex32::new(0.0, 0.0));
        self.reference.compute(
            &self.points,
            &g,
            wavelength_m,
            Model::Fresnel,
            Zone::Nyquist,
            &mut self.field,
        )?;
        let recon = self.recon.get_or_insert_with(|| Reconstructor::new(&g, 2));
        recon.intensity(
            &self.field,
            wavelength_m,
            self.depth_m,
            &mut self.reference_intensity,
        )?;
        Ok(true)
    }

    /// The exact reconstruction's brightest pixel.
    fn reference_peak(&self) -> f64 {
        self.reference_intensity
            .iter()
            .fold(0.0f64, |m, &v| m.max(f64::from(v)))
    }

    /// Summed squared difference of `engine`'s reconstruction of the crop from the exact one.
    fn squared_error(
        &mut self,
        engine: &mut dyn CghEngine,
        wavelength_m: f64,
    ) -> Result<f64, CghError> {
        let waves = [Wave {
            wavelength_m,
            points: &self.points,
        }];
        let g = self.geometry;
        let field = std::slice::from_mut(&mut self.extended_field);
        engine.compute(&self.extended, &waves, field)?;
        // The crop: the widened grid's rows and columns from `margin` on (the same pixels).
        let (w, m, ew) = (g.width as usize, self.margin, self.extended.width as usize);
        self.field.clear();
        for row in self
            .extended_field
            .chunks(ew)
            .skip(m)
            .take(g.height as usize)
        {
            self.field.extend_from_slice(&row[m..m + w]);
        }
        let recon = self.recon.get_or_insert_with(|| Reconstructor::new(&g, 2));
        recon.intensity(&self.field, wavelength_m, self.depth_m, &mut self.intensity)?;
        Ok(self
            .intensity
            .iter()
            .zip(&self.reference_intensity)
            .map(|(&a, &b)| {
                let d = f64::from(a) - f64::from(b);
                // A non-finite sample is no image at all there.
                if d.is_finite() { d * d } else { f64::MAX }
            })
            .sum())
    }
}

/// What a measurement works on, away from the hologram's thread: the probe engines (one per
/// candidate, small), the probe, a copy of the points, and the results.
struct Lab {
    engines: Vec<Box<dyn CghEngine>>,
    probe: Option<Probe>,
    rng: Rng,
    geometry: HologramGeometry,
    /// Per wave: wavelength (metres), its points.
    waves: Vec<(f64, Vec<CghPoint>)>,
    /// Which waves to probe.
    probe_waves: Vec<usize>,
    /// Per candidate, per probed wave (as `probe_waves`), PSNR, dB.
    results: Vec<Vec<f64>>,
    /// Crops per probed wave.
    crops: usize,
}

impl Lab {
    /// Every candidate's PSNR on every wave in `probe_waves`.
    fn measure(&mut self) -> Result<(), CghError> {
        let probe = match &mut self.probe {
            Some(p) if p.full == self.geometry => p,
            slot => slot.insert(Probe::new(&self.geometry)),
        };
        let mut sse = vec![0.0f64; self.engines.len()];
        self.results = vec![Vec::new(); self.engines.len()];
        for &k in &self.probe_waves {
            let (lambda, points) = (self.waves[k].0, &self.waves[k].1);
            sse.iter_mut().for_each(|e| *e = 0.0);
            let (mut pixels, mut peak) = (0usize, 0.0f64);
            let (mut crops, mut crop) = (self.crops, 0);
            while crop < crops {
                crop += 1;
                let lit = probe.prepare(points, lambda, &mut self.rng)?;
                // No more crops than it takes to cover the hologram once (the whole of it: one).
                crops = crops.min(self.geometry.pixels().div_ceil(probe.geometry.pixels()));
                pixels += probe.geometry.pixels();
                if !lit {
                    // Dark there in every method: no error, but counted in the mean.
                    continue;
                }
                peak = peak.max(probe.reference_peak());
                for (e, acc) in self.engines.iter_mut().zip(&mut sse) {
                    *acc += probe.squared_error(e.as_mut(), lambda)?;
                }
            }
            for (r, &e) in self.results.iter_mut().zip(&sse) {
                r.push(if e == 0.0 {
                    f64::INFINITY
                } else if peak == 0.0 {
                    0.0
                } else {
                    10.0 * (peak * peak * pixels as f64 / e).log10()
                });
            }
        }
        Ok(())
    }
}

/// The PSNR (dB) of the hologram `settings` describe, made by `factory`'s engine, of `waves` on
/// `geometry`, measured as `auto` measures its candidates (on `crops` random crops per wave,
/// seeded by `seed`, against the f64 sum's reconstruction): the worst wave's.
pub fn measured_psnr_db(
    settings: &EngineSettings,
    factory: &dyn EngineFactory,
    geometry: &HologramGeometry,
    waves: &[Wave<'_>],
    crops: usize,
    seed: u64,
) -> Result<f64, CghError> {
    let mut lab = Lab {
        engines: vec![factory.engine(settings)?],
        probe: None,
        rng: Rng::new(seed),
        geometry: *geometry,
        waves: waves
            .iter()
            .map(|w| (w.wavelength_m, w.points.to_vec()))
            .collect(),
        probe_waves: (0..waves.len()).collect(),
        results: Vec::new(),
        crops: crops.max(1),
    };
    lab.measure()?;
    Ok(lab.results[0]
        .iter()
        .copied()
        .map(|db| if db.is_nan() { 0.0 } else { db })
        .fold(f64::INFINITY, f64::min))
}

/// The `auto` engine: see the module's description. Its errors are measured on a thread of
/// its own, so that a measurement never holds a hologram up; until the first is in, the
/// holograms are computed by the fast direct sum (within any budget).
pub struct AutoEngine {
    settings: EngineSettings,
    factory: Box<dyn EngineFactory>,
    candidates: Vec<Candidate>,
    /// The candidate computing the holograms, and its full-size engine.
    live: Option<(usize, Box<dyn CghEngine>)>,
    /// Candidates within the budget still to be timed, each on a live hologram.
    trials: Vec<usize>,
    /// The geometry the candidates were timed on.
    geometry: Option<HologramGeometry>,
    /// The lab when no measurement runs.
    lab: Option<Lab>,
    measuring: Option<std::thread::JoinHandle<(Lab, Result<(), CghError>)>>,
    /// When the last measurement started.
    last_round: Option<Instant>,
    /// Measurements applied.
    rounds: u64,
    /// The choice the trials last settled on, and how often it changed.
    settled_on: Option<usize>,
    switches: u64,
}

/// The direct sum every auto engine starts with: [`auto_candidates`]'s first.
const FAST: usize = 0;

impl AutoEngine {
    /// An `auto` engine for `settings` (method [`Method::Auto`]; its `min_psnr_db` and
    /// `auto_refresh_s`), its candidates ([`auto_candidates`]) made by `factory`.
    pub fn new(
        settings: &EngineSettings,
        factory: Box<dyn EngineFactory>,
    ) -> Result<Self, CghError> {
        settings.validate()?;
        let all = auto_candidates();
        let engines = all
            .iter()
            .map(|s| factory.engine(s))
            .collect::<Result<Vec<_>, CghError>>()?;
        let candidates = all
            .into_iter()
            .map(|s| Candidate {
                settings: s,
                psnr_db: f64::NAN,
                wave_psnr_db: Vec::new(),
                seconds: None,
                timed_points: 0,
                timed_round: 0,
            })
            .collect();
        Ok(Self {
            settings: *settings,
            factory,
            candidates,
            live: None,
            trials: Vec::new(),
            geometry: None,
            lab: Some(Lab {
                engines,
                probe: None,
                rng: Rng::new(0x6175_746f),
                geometry: HologramGeometry {
                    width: 1,
                    height: 1,
                    pitch_m: 8e-6,
                },
                waves: Vec::new(),
                probe_waves: Vec::new(),
                results: Vec::new(),
                crops: PROBE_CROPS,
            }),
            measuring: None,
            last_round: None,
            rounds: 0,
            settled_on: None,
            switches: 0,
        })
    }

    /// Starts a measurement on a copy of `waves` when one is due and none runs: every wave the
    /// first time, then one in turn.
    fn start_measuring(&mut self, geometry: &HologramGeometry, waves: &[Wave<'_>]) {
        let refresh = Duration::from_secs_f64(self.settings.auto_refresh_s);
        let due = self.last_round.is_none_or(|t| t.elapsed() >= refresh);
        if !due || waves.is_empty() {
            return;
        }
        let Some(mut lab) = self.lab.take() else {
            return;
        };
        self.last_round = Some(Instant::now());
        lab.geometry = *geometry;
        lab.waves.clear();
        lab.waves
            .extend(waves.iter().map(|w| (w.wavelength_m, w.points.to_vec())));
        lab.probe_waves = if self.rounds == 0 {
            (0..waves.len()).collect()
        } else {
            vec![self.rounds as usize % waves.len()]
        };
        self.measuring = Some(std::thread::spawn(move || {
            let r = lab.measure();
            (lab, r)
        }));
    }

    /// Applies a finished measurement: the candidates' errors, and the trials it calls for.
    fn harvest(&mut self, waves: usize, points: usize) -> Result<(), CghError> {
        if !self.measuring.as_ref().is_some_and(|h| h.is_finished()) {
            return Ok(());
        }
        let Some(handle) = self.measuring.take() else {
            return Ok(());
        };
        let (lab, result) = handle
            .join()
            .map_err(|_| CghError::Device("auto: the measuring thread panicked".into()))?;
        let applied = result.map(|()| {
            for (c, r) in self.candidates.iter_mut().zip(&lab.results) {
                c.wave_psnr_db.resize(waves, f64::INFINITY);
                for (&k, &db) in lab.probe_waves.iter().zip(r) {
                    if let Some(slot) = c.wave_psnr_db.get_mut(k) {
                        // A NaN PSNR would pass no comparison: count it as no image at all.
                        *slot = if db.is_nan() { 0.0 } else { db };
                    }
                }
                c.psnr_db = c.wave_psnr_db.iter().copied().fold(f64::INFINITY, f64::min);
            }
        });
        self.lab = Some(lab);
        applied?;
        self.rounds += 1;
        self.plan_trials(points);
        Ok(())
    }

    /// The candidates within the budget, or the most accurate one when none is.
    fn passing(&self) -> Vec<usize> {
        let budget = self.settings.min_psnr_db;
        let ok: Vec<usize> = (0..self.candidates.len())
            .filter(|&i| self.candidates[i].psnr_db >= budget)
            .collect();
        if !ok.is_empty() {
            return ok;
        }
        let best = (0..self.candidates.len()).max_by(|&a, &b| {
            self.candidates[a]
                .psnr_db
                .total_cmp(&self.candidates[b].psnr_db)
        });
        best.into_iter().collect()
    }

    /// Which candidates within the budget are timed next: those never timed, timed on a much
    /// different scene or long ago, or that might beat the best; not the one computing now.
    fn plan_trials(&mut self, points: usize) {
        let passing = self.passing();
        let best = passing
            .iter()
            .filter_map(|&i| self.candidates[i].seconds)
            .fold(f64::INFINITY, f64::min);
        let live = self.live.as_ref().map(|(i, _)| *i);
        let rounds = self.rounds;
        self.trials = passing
            .into_iter()
            .filter(|&i| {
                let c = &self.candidates[i];
                let similar = points.abs_diff(c.timed_points) * 4 <= c.timed_points;
                let recent = rounds - c.timed_round < RETIME_ROUNDS;
                let hopeless = c.seconds.is_some_and(|s| s > 2.0 * best);
                Some(i) != live && !(hopeless && similar && recent)
            })
            .collect();
    }

    /// Whether the candidate computing now is within the budget (or the best there is).
    fn live_passes(&self) -> bool {
        self.live
            .as_ref()
            .is_some_and(|(i, _)| self.passing().contains(i))
    }

    /// Once the trials are done: counts a choice that differs from the one before.
    fn note_settled(&mut self) {
        if !self.trials.is_empty() || self.measuring.is_some() || self.rounds == 0 {
            return;
        }
        let Some((i, _)) = self.live.as_ref() else {
            return;
        };
        if self.settled_on.is_some_and(|j| j != *i) {
            self.switches += 1;
        }
        self.settled_on = Some(*i);
    }

    /// What computes holograms now, with what was measured of it (`None` until the first
    /// measurement is in).
    pub fn choice(&self) -> Option<AutoChoice> {
        let (i, _) = self.live.as_ref()?;
        let c = &self.candidates[*i];
        if c.psnr_db.is_nan() {
            return None;
        }
        Some(AutoChoice {
            settings: c.settings,
            psnr_db: c.psnr_db,
            seconds: c.seconds.unwrap_or(0.0),
            within_budget: c.psnr_db >= self.settings.min_psnr_db,
            rounds: self.rounds,
            switches: self.switches,
            settled: self.trials.is_empty() && self.measuring.is_none(),
        })
    }

    /// Measures again at the next hologram, however recent the last measurement.
    pub fn measure_again(&mut self) {
        self.last_round = None;
    }

    /// Changes the budget (dB): the measured errors are judged against it from the next
    /// hologram on, and a new measurement starts.
    pub fn set_min_psnr_db(&mut self, min_psnr_db: f64) {
        self.settings.min_psnr_db = min_psnr_db;
        self.last_round = None;
        let points = self
            .live
            .as_ref()
            .map_or(0, |(i, _)| self.candidates[*i].timed_points);
        self.plan_trials(points);
    }
}

impl CghEngine for AutoEngine {
    fn settings(&self) -> EngineSettings {
        self.settings
    }

    fn compute(
        &mut self,
        geometry: &HologramGeometry,
        waves: &[Wave<'_>],
        fields: &mut [Vec<Complex32>],
    ) -> Result<CghStats, CghError> {
        let points: usize = waves.iter().map(|w| w.points.len()).sum();
        if self.geometry != Some(*geometry) {
            // Times on another geometry say nothing about this one.
            self.geometry = Some(*geometry);
            self.candidates.iter_mut().for_each(|c| c.seconds = None);
            self.live = None;
            self.last_round = None;
        }
        self.harvest(waves.len(), points)?;
        self.start_measuring(geometry, waves);
        // A trial (a candidate within the budget, timed on this hologram), else the choice,
        // else (before the first measurement) the fast direct sum.
        let trial = self.trials.pop();
        let index = trial
            .or(self.live.as_ref().map(|(i, _)| *i))
            .unwrap_or(FAST);
        let mut engine = match self.live.take() {
            Some((i, e)) if i == index => e,
            other => {
                self.live = other;
                self.factory.engine(&self.candidates[index].settings)?
            }
        };
        let t = Instant::now();
        let stats = engine.compute(geometry, waves, fields)?;
        let s = t.elapsed().as_secs_f64();
        let rounds = self.rounds;
        let c = &mut self.candidates[index];
        // A trial's time is its measurement; the live engine's follows the scene.
        c.seconds = Some(match (trial, c.seconds) {
            (None, Some(old)) => 0.8 * old + 0.2 * s,
            _ => s,
        });
        c.timed_points = points;
        c.timed_round = rounds;
        let faster = |me: &Self| {
            me.live
                .as_ref()
                .and_then(|(i, _)| me.candidates[*i].seconds)
                .is_none_or(|live_s| s < live_s)
        };
        if trial.is_none() || !self.live_passes() || faster(self) {
            self.live = Some((index, engine));
        }
        self.note_settled();
        Ok(stats)
    }

    fn choice(&self) -> Option<AutoChoice> {
        AutoEngine::choice(self)
    }
}

impl Drop for AutoEngine {
    fn drop(&mut self) {
        // A measurement still running finishes on its own; nothing waits for it.
        drop(self.measuring.take());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CpuEngines, cpu_engine, psnr_db};

    const G: HologramGeometry = HologramGeometry {
        width: 256,
        height: 192,
        pitch_m: 8e-6,
    };
    const LAMBDAS: [f64; 3] = [638e-9, 520e-9, 450e-9];

    /// `n` random points over the middle of the aperture, `depth_m` +- `spread_m`.
    fn scene(n: usize, depth_m: f64, spread_m: f64, seed: u64) -> Vec<CghPoint> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| CghPoint {
                x_m: rng.range(-0.7e-3, 0.7e-3),
                y_m: rng.range(-0.5e-3, 0.5e-3),
                z_m: depth_m + rng.range(-spread_m, spread_m),
                amplitude: rng.range(0.3, 1.0) as f32,
            })
            .collect()
    }

    fn auto(min_psnr_db: f64, refresh_s: f64) -> AutoEngine {
        let s = EngineSettings {
            method: Method::Auto,
            min_psnr_db,
            auto_refresh_s: refresh_s,
            ..EngineSettings::default()
        };
        AutoEngine::new(&s, Box::new(CpuEngines)).expect("auto engine")
    }

    /// Holograms of `pts` until the engine has measured and timed its candidates (each a
    /// valid hologram); the last one's fields.
    fn settle(g: &HologramGeometry, e: &mut AutoEngine, pts: &[CghPoint]) -> Vec<Vec<Complex32>> {
        settle_at(g, &LAMBDAS, e, pts)
    }

    fn settle_at(
        g: &HologramGeometry,
        lambdas: &[f64],
        e: &mut AutoEngine,
        pts: &[CghPoint],
    ) -> Vec<Vec<Complex32>> {
        for _ in 0..200 {
            compute_at(g, lambdas, e, pts);
            if e.choice().is_some_and(|c| c.settled) {
                // The chosen engine's own hologram (the last may have been a trial's).
                return compute_at(g, lambdas, e, pts);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("auto did not settle: {:?}", e.choice());
    }

    fn compute_on(
        g: &HologramGeometry,
        e: &mut dyn CghEngine,
        pts: &[CghPoint],
    ) -> Vec<Vec<Complex32>> {
        compute_at(g, &LAMBDAS, e, pts)
    }

    fn compute_at(
        g: &HologramGeometry,
        lambdas: &[f64],
        e: &mut dyn CghEngine,
        pts: &[CghPoint],
    ) -> Vec<Vec<Complex32>> {
        let waves: Vec<Wave<'_>> = lambdas
            .iter()
            .map(|&l| Wave {
                wavelength_m: l,
                points: pts,
            })
            .collect();
        let mut fields = vec![Vec::new(); lambdas.len()];
        e.compute(g, &waves, &mut fields).expect("compute");
        fields
    }

    /// The worst wavelength's PSNR of `fields` against the f64 sum, over the whole hologram
    /// (not the engine's probe), reconstructed at `depth_m`.
    fn full_psnr(
        g: &HologramGeometry,
        fields: &[Vec<Complex32>],
        pts: &[CghPoint],
        depth_m: f64,
    ) -> f64 {
        let mut exact = cpu_engine(&EngineSettings {
            method: Method::Reference,
            ..EngineSettings::default()
        })
        .expect("reference");
        let want = compute_on(g, exact.as_mut(), pts);
        let mut recon = Reconstructor::new(g, 2);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        LAMBDAS
            .iter()
            .enumerate()
            .map(|(k, &l)| {
                recon.intensity(&fields[k], l, depth_m, &mut a).unwrap();
                recon.intensity(&want[k], l, depth_m, &mut b).unwrap();
                psnr_db(&a, &b)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// 512 x 384: large enough for the FFT methods to beat the direct sums.
    const LARGE: HologramGeometry = HologramGeometry {
        width: 512,
        height: 384,
        pitch_m: 8e-6,
    };

    /// `scene` spread over the larger hologram.
    fn wide(n: usize, spread_m: f64, seed: u64) -> Vec<CghPoint> {
        let mut p = scene(n, 0.02, spread_m, seed);
        p.iter_mut().for_each(|p| {
            p.x_m *= 2.0;
            p.y_m *= 2.0;
        });
        p
    }

    #[test]
    fn the_choice_meets_the_budget_on_the_whole_hologram() {
        let pts = wide(1200, 1e-3, 1);
        let mut e = auto(35.0, 3600.0);
        assert!(e.choice().is_none());
        let fields = settle(&LARGE, &mut e, &pts);
        let c = e.choice().expect("a choice");
        assert!(c.within_budget && c.psnr_db >= 35.0, "{c:?}");
        // Which method wins is the machine's timing (an approximation on some CPUs, the tiled
        // GEMM on others): not asserted. What is tested is the probe's estimate of the error.
        assert!(c.seconds > 0.0 && c.rounds == 1, "{c:?}");
        assert_eq!(e.settings().method, Method::Auto);
        // Measured on a probe, checked here on the whole hologram against the f64 sum.
        let db = full_psnr(&LARGE, &fields, &pts, 0.02);
        eprintln!("{c:?}: {db:.1} dB over the hologram");
        assert!(db >= 34.0, "{}: {db:.1} dB over the hologram", c.settings);
        for f in &fields {
            assert!(f.iter().all(|v| v.re.is_finite() && v.im.is_finite()));
        }
    }

    #[test]
    fn a_tighter_budget_switches_to_a_more_accurate_method() {
        let pts = scene(400, 0.02, 2e-3, 2);
        let mut e = auto(25.0, 3600.0);
        settle_at(&G, &[450e-9], &mut e, &pts);
        let loose = e.choice().expect("choice");
        eprintln!("25 dB: {loose:?}");
        assert!(loose.within_budget, "{loose:?}");
        // Beyond what any approximation reaches: only a direct sum (f32 rounding) is left.
        e.set_min_psnr_db(70.0);
        settle_at(&G, &[450e-9], &mut e, &pts);
        let tight = e.choice().expect("choice");
        assert!(
            matches!(tight.settings.method, Method::Fast | Method::Gemm),
            "{tight:?}"
        );
        assert!(tight.psnr_db >= 70.0 && tight.rounds >= 2, "{tight:?}");
        assert!(tight.psnr_db >= loose.psnr_db);
        if tight.settings != loose.settings {
            assert!(tight.switches > loose.switches, "{loose:?} {tight:?}");
        }
        // A budget nothing meets: the most accurate candidate, said to be below it.
        e.set_min_psnr_db(1e4);
        settle_at(&G, &[450e-9], &mut e, &pts);
        let none = e.choice().expect("choice");
        assert!(!none.within_budget, "{none:?}");
    }

    #[test]
    fn the_choice_follows_the_scene() {
        // Refreshed at every hologram, on a hologram large enough for the FFT methods to pay.
        let mut e = auto(30.0, 3600.0);
        let mut run = |pts: &[CghPoint]| {
            e.measure_again();
            settle_at(&LARGE, &[520e-9], &mut e, pts);
            e.choice().expect("choice")
        };
        // Many points: a direct sum costs points x zone pixels, an FFT method a little more
        // than its FFTs. A handful: the other way round. (15,000 points: with the AVX-512
        // panels the direct sum of 3,000 was as quick as the FFTs on this hologram.)
        let many = run(&wide(15_000, 2e-3, 3));
        let few = run(&wide(10, 2e-3, 4));
        let again = run(&wide(15_000, 2e-3, 5));
        eprintln!("many: {many:?}\nfew: {few:?}\nagain: {again:?}");
        let direct = |c: &AutoChoice| matches!(c.settings.method, Method::Fast | Method::Gemm);
        assert!(many.within_budget && few.within_budget, "{many:?} {few:?}");
        assert!(!direct(&many) && direct(&few), "{many:?} {few:?}");
        assert!(
            !direct(&again) && again.rounds == 3 && again.switches == 2,
            "{again:?}"
        );
    }

    #[test]
    fn an_empty_scene_computes_a_dark_field() {
        let mut e = auto(40.0, 3600.0);
        let fields = settle(&G, &mut e, &[]);
        assert!(fields.iter().all(|f| f.len() == G.pixels()));
        assert!(fields.iter().flatten().all(|v| v.norm() == 0.0));
    }

    #[test]
    fn bad_budgets_are_refused() {
        for (db, refresh) in [(f64::NAN, 1.0), (-1.0, 1.0), (40.0, 0.0)] {
            let s = EngineSettings {
                method: Method::Auto,
                min_psnr_db: db,
                auto_refresh_s: refresh,
                ..EngineSettings::default()
            };
            assert!(AutoEngine::new(&s, Box::new(CpuEngines)).is_err());
        }
    }
}
