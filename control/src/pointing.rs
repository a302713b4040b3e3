//! The pointing model of a German equatorial mount: the standard TPOINT terms, how they move
//! the axes away from the ideal pose, and their least-squares fit from sync observations.
//!
//! A real mount does not point where its ideal geometry says: the encoders' zero is not the
//! axes' (index errors), the tube is not square to the declination axis (collimation), the
//! axes are not square to each other, the polar axis is not on the pole, the tube and the
//! declination axis bend under gravity. Each effect is one term with a fixed functional form
//! of the mechanical hour angle `h` and declination `δ` (TPOINT's names and forms):
//!
//! | term | effect | ΔH (along HA) | Δδ (along Dec) |
//! |---|---|---|---|
//! | IH  | HA index error | IH | |
//! | ID  | Dec index error | | ID |
//! | CH  | collimation (east–west) | CH·sec δ | |
//! | NP  | HA/Dec non-perpendicularity | NP·tan δ | |
//! | MA  | polar axis left–right of the pole | −MA·cos h·tan δ | MA·sin h |
//! | ME  | polar axis above–below the pole | ME·sin h·tan δ | ME·cos h |
//! | TF  | tube flexure (∝ sin of zenith distance) | TF·cos φ·sin h·sec δ | TF·(cos φ·cos h·sin δ − sin φ·cos δ) |
//! | DAF | declination-axis flexure | −DAF·(cos φ·cos h + sin φ·tan δ) | |
//!
//! (φ: latitude). Δ is what the axes must be turned *beyond* the ideal pose for the tube to
//! see the target: `mount = ideal + Δ`. All terms are in arcseconds, as TPOINT reports them.
//!
//! The mechanical frame is the axis angles' own ([`AxisAngles`]): `h = ra_deg + 90°`,
//! `δ = dec_deg`. On the west side of the pier the declination axis is past the pole
//! (`δ = 180° − δ_sky`), so the terms that depend on which side the tube is on (ID, CH, NP,
//! DAF) change sign across a meridian flip by themselves, as on the real mount, while the
//! polar-axis and flexure terms do not.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::mount::AxisAngles;

/// One term of the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "UPPERCASE")]
pub enum Term {
    IH,
    ID,
    CH,
    NP,
    MA,
    ME,
    TF,
    DAF,
}

impl Term {
    /// In the order the fit takes them up: the ones one or two stars already determine first.
    pub const ALL: [Term; 8] = [
        Term::IH,
        Term::ID,
        Term::MA,
        Term::ME,
        Term::CH,
        Term::NP,
        Term::TF,
        Term::DAF,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Term::IH => "IH",
            Term::ID => "ID",
            Term::CH => "CH",
            Term::NP => "NP",
            Term::MA => "MA",
            Term::ME => "ME",
            Term::TF => "TF",
            Term::DAF => "DAF",
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Term::IH => "hour-angle index error",
            Term::ID => "declination index error",
            Term::CH => "east-west collimation error",
            Term::NP => "non-perpendicularity of the HA and Dec axes",
            Term::MA => "polar axis misaligned left-right",
            Term::ME => "polar axis misaligned in elevation",
            Term::TF => "tube flexure",
            Term::DAF => "declination-axis flexure",
        }
    }

    pub fn parse(s: &str) -> Option<Term> {
        Term::ALL
            .into_iter()
            .find(|t| t.name().eq_ignore_ascii_case(s.trim()))
    }

    /// (∂ΔH, ∂Δδ) per arcsecond of this term at mechanical (h, δ), latitude φ (rad).
    fn partials(self, h: f64, d: f64, lat: f64) -> (f64, f64) {
        let (sh, ch) = h.sin_cos();
        let (sd, cd) = d.sin_cos();
        let (sp, cp) = lat.sin_cos();
        // sec δ and tan δ grow without bound at the pole; a mount is never asked to point
        // within 0.01° of it by this model (the fit drops such stars, GOTO clamps).
        let cd = if cd.abs() < 1e-4 {
            1e-4_f64.copysign(cd)
        } else {
            cd
        };
        let (sec, tan) = (1.0 / cd, sd / cd);
        match self {
            Term::IH => (1.0, 0.0),
            Term::ID => (0.0, 1.0),
            Term::CH => (sec, 0.0),
            Term::NP => (tan, 0.0),
            Term::MA => (-ch * tan, sh),
            Term::ME => (sh * tan, ch),
            Term::TF => (cp * sh * sec, cp * ch * sd - sp * cd),
            Term::DAF => (-(cp * ch + sp * tan), 0.0),
        }
    }
}

/// The model's coefficients, arcseconds. Zero everywhere: a perfect mount.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointingTerms {
    #[serde(default)]
    pub ih: f64,
    #[serde(default)]
    pub id: f64,
    #[serde(default)]
    pub ch: f64,
    #[serde(default)]
    pub np: f64,
    #[serde(default)]
    pub ma: f64,
    #[serde(default)]
    pub me: f64,
    #[serde(default)]
    pub tf: f64,
    #[serde(default)]
    pub daf: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointingError {
    #[error("pointing term {0} = {1}″ is not finite or above 7200″ (2°): not a pointing error")]
    OutOfRange(&'static str, f64),
    #[error("{0}")]
    Fit(String),
}

/// Largest term accepted, arcsec: beyond two degrees it is a wrong park position or time, not
/// a model. (One degree was too tight: ConformU's 60′ test sync, on top of the mount's own
/// arcminutes, needs a little more.)
pub const MAX_TERM_ARCSEC: f64 = 7200.0;

const ARCSEC: f64 = 1.0 / 3600.0;

impl PointingTerms {
    pub fn get(&self, t: Term) -> f64 {
        match t {
            Term::IH => self.ih,
            Term::ID => self.id,
            Term::CH => self.ch,
            Term::NP => self.np,
            Term::MA => self.ma,
            Term::ME => self.me,
            Term::TF => self.tf,
            Term::DAF => self.daf,
        }
    }

    pub fn set(&mut self, t: Term, v: f64) {
        let slot = match t {
            Term::IH => &mut self.ih,
            Term::ID => &mut self.id,
            Term::CH => &mut self.ch,
            Term::NP => &mut self.np,
            Term::MA => &mut self.ma,
            Term::ME => &mut self.me,
            Term::TF => &mut self.tf,
            Term::DAF => &mut self.daf,
        };
        *slot = v;
    }

    pub fn validate(&self) -> Result<(), PointingError> {
        for t in Term::ALL {
            let v = self.get(t);
            if !(v.is_finite() && v.abs() <= MAX_TERM_ARCSEC) {
                return Err(PointingError::OutOfRange(t.name(), v));
            }
        }
        Ok(())
    }

    pub fn is_zero(&self) -> bool {
        Term::ALL.iter().all(|t| self.get(*t) == 0.0)
    }

    /// (ΔH, Δδ) in degrees at the mechanical pose `a`, latitude `lat_deg`.
    pub fn correction(&self, a: AxisAngles, lat_deg: f64) -> (f64, f64) {
        let (h, d) = mechanical(a);
        let lat = lat_deg.to_radians();
        Term::ALL.iter().fold((0.0, 0.0), |(x, y), t| {
            let (ph, pd) = t.partials(h, d, lat);
            let c = self.get(*t) * ARCSEC;
            (x + c * ph, y + c * pd)
        })
    }

    /// Where the axes must go for the tube to point where the ideal pose `ideal` would.
    pub fn to_mount(&self, ideal: AxisAngles, lat_deg: f64) -> AxisAngles {
        let (dh, dd) = self.correction(ideal, lat_deg);
        AxisAngles {
            ra_deg: ideal.ra_deg + dh,
            dec_deg: ideal.dec_deg + dd,
        }
    }

    /// The ideal pose the tube points at when the axes stand at `mount` (the inverse of
    /// [`Self::to_mount`], by fixed-point iteration: the correction changes by far less than
    /// itself over its own size).
    pub fn to_ideal(&self, mount: AxisAngles, lat_deg: f64) -> AxisAngles {
        let mut ideal = mount;
        for _ in 0..8 {
            let (dh, dd) = self.correction(ideal, lat_deg);
            let next = AxisAngles {
                ra_deg: mount.ra_deg - dh,
                dec_deg: mount.dec_deg - dd,
            };
            let moved = (next.ra_deg - ideal.ra_deg)
                .abs()
                .max((next.dec_deg - ideal.dec_deg).abs());
            ideal = next;
            if moved < 1e-9 {
                break;
            }
        }
        ideal
    }
}

/// Mechanical hour angle and declination, rad.
fn mechanical(a: AxisAngles) -> (f64, f64) {
    ((a.ra_deg + 90.0).to_radians(), a.dec_deg.to_radians())
}

/// One pointing observation: where the axes stood, and the ideal pose of where the tube
/// truly pointed (from a plate solve or a centred star).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    pub mount: AxisAngles,
    pub sky: AxisAngles,
}

impl Observation {
    /// The miss on the sky of a model at this observation, arcsec.
    pub fn miss_arcsec(&self, terms: &PointingTerms, lat_deg: f64) -> f64 {
        let want = terms.to_mount(self.sky, lat_deg);
        let (dh, dd) = (
            want.ra_deg - self.mount.ra_deg,
            want.dec_deg - self.mount.dec_deg,
        );
        let cd = self.sky.dec_deg.to_radians().cos().abs();
        ((dh * cd).powi(2) + dd.powi(2)).sqrt() * 3600.0
    }
}

/// One fitted term: its value and standard error, arcsec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FittedTerm {
    pub term: Term,
    pub value: f64,
    pub sigma: f64,
}

/// A fit, reported as TPOINT does: each term with its uncertainty, and the sky RMS of the
/// observations before (no model) and after.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    pub terms: Vec<FittedTerm>,
    /// Terms the observations cannot determine (not enough stars, or too little spread).
    pub undetermined: Vec<Term>,
    pub observations: usize,
    pub rms_before_arcsec: f64,
    pub rms_after_arcsec: f64,
    /// The fitted model (undetermined terms zero).
    pub model: PointingTerms,
}

/// Stars within this of the pole are left out of a fit: sec δ and tan δ make them weigh
/// everything else down.
const POLE_GUARD_DEG: f64 = 0.5;

/// How many terms a fit of `observations` may take up: the term set grows with the points, as
/// INDI's alignment subsystem grows it (1–2 → 2, 3–4 → 4, 5 → 5, 6–7 → 6), so that a few syncs
/// fit an offset and a few corrections, never terms that two points cannot tell from noise;
/// from 8 on every term the data determine.
pub fn max_terms(observations: usize) -> usize {
    match observations {
        0..=2 => 2,
        3..=4 => 4,
        5 => 5,
        6..=7 => 6,
        _ => Term::ALL.len(),
    }
}

/// Least-squares fit of the terms the observations determine, in [`Term::ALL`] order: a term
/// is taken up only if it is not (nearly) a combination of those already in, only while there
/// are more residuals than unknowns, and no more than [`max_terms`]. One star: IH and ID (an
/// offset).
pub fn fit(obs: &[Observation], lat_deg: f64) -> Result<Fit, PointingError> {
    let used: Vec<&Observation> = obs
        .iter()
        .filter(|o| {
            o.sky.dec_deg.is_finite()
                && o.mount.dec_deg.is_finite()
                && o.sky.ra_deg.is_finite()
                && o.mount.ra_deg.is_finite()
                && (90.0 - to_sky_dec(o.sky.dec_deg).abs()) > POLE_GUARD_DEG
        })
        .collect();
    if used.is_empty() {
        return Err(PointingError::Fit(
            "no usable observation (none given, or all within 0.5° of the pole)".into(),
        ));
    }
    let lat = lat_deg.to_radians();
    // Rows: each observation gives ΔH·cos δ and Δδ, both on-sky arcseconds.
    let n = 2 * used.len();
    let mut y = DVector::zeros(n);
    let mut columns: Vec<(Term, DVector<f64>)> = Vec::new();
    for t in Term::ALL {
        let mut col = DVector::zeros(n);
        for (k, o) in used.iter().enumerate() {
            let (h, d) = mechanical(o.sky);
            let cd = d.cos().abs();
            let (ph, pd) = t.partials(h, d, lat);
            col[2 * k] = ph * cd;
            col[2 * k + 1] = pd;
        }
        columns.push((t, col));
    }
    for (k, o) in used.iter().enumerate() {
        let cd = o.sky.dec_deg.to_radians().cos().abs();
        y[2 * k] = (o.mount.ra_deg - o.sky.ra_deg) * 3600.0 * cd;
        y[2 * k + 1] = (o.mount.dec_deg - o.sky.dec_deg) * 3600.0;
    }
    let rms = |r: &DVector<f64>| (r.norm_squared() / used.len() as f64).sqrt();
    let rms_before = rms(&y);
    // Take a term up if its column keeps the design well conditioned.
    let mut chosen: Vec<usize> = Vec::new();
    let mut undetermined = Vec::new();
    for (i, (t, _)) in columns.iter().enumerate() {
        let mut trial = chosen.clone();
        trial.push(i);
        // Keep one residual of freedom per term beyond the unknowns, for the uncertainties,
        // except for the single-star offset (2 residuals, IH and ID).
        let room = (trial.len() < n || (trial.len() == n && n == 2))
            && trial.len() <= max_terms(used.len());
        if room && well_conditioned(&design(&columns, &trial)) {
            chosen = trial;
        } else {
            undetermined.push(*t);
        }
    }
    let a = design(&columns, &chosen);
    let ata = a.transpose() * &a;
    let inv = ata
        .clone()
        .try_inverse()
        .ok_or_else(|| PointingError::Fit("the normal equations are singular".into()))?;
    let x = &inv * a.transpose() * &y;
    let resid = &y - &a * &x;
    let dof = n.saturating_sub(chosen.len());
    let s2 = if dof > 0 {
        resid.norm_squared() / dof as f64
    } else {
        0.0
    };
    let mut model = PointingTerms::default();
    let mut terms = Vec::new();
    for (j, &i) in chosen.iter().enumerate() {
        let t = columns[i].0;
        model.set(t, x[j]);
        terms.push(FittedTerm {
            term: t,
            value: x[j],
            sigma: (s2 * inv[(j, j)]).max(0.0).sqrt(),
        });
    }
    model.validate().map_err(|e| {
        PointingError::Fit(format!(
            "the fit is not a pointing model ({e}): are the observations of the same mount?"
        ))
    })?;
    Ok(Fit {
        terms,
        undetermined,
        observations: used.len(),
        rms_before_arcsec: rms_before,
        rms_after_arcsec: rms(&resid),
        model,
    })
}

/// The sky declination of an axis declination (past the pole on the west side).
fn to_sky_dec(d: f64) -> f64 {
    if d.abs() <= 90.0 {
        d
    } else {
        (180.0 - d.abs()).copysign(d)
    }
}

fn design(columns: &[(Term, DVector<f64>)], which: &[usize]) -> DMatrix<f64> {
    let n = columns.first().map_or(0, |c| c.1.len());
    DMatrix::from_fn(n, which.len(), |r, c| columns[which[c]].1[r])
}

/// Columns normalised, the smallest singular value is not lost against the largest: a term
/// the others (nearly) reproduce cannot be told apart from them with these stars.
fn well_conditioned(a: &DMatrix<f64>) -> bool {
    let mut a = a.clone();
    for mut c in a.column_iter_mut() {
        let norm = c.norm();
        if norm < 1e-12 {
            return false;
        }
        c /= norm;
    }
    let sv = a.singular_values();
    let (min, max) = sv.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), s| {
        (lo.min(*s), hi.max(*s))
    });
    max > 0.0 && min / max > 0.02
}

/// What the mount node keeps of its pointing: the model in force, the observations it was
/// fitted from, and that fit. Persisted as JSON (the mount node reads it at start and writes
/// it on every change).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointingModel {
    pub terms: PointingTerms,
    #[serde(default)]
    pub observations: Vec<Observation>,
    #[serde(default)]
    pub fit: Option<Fit>,
}

impl Fit {
    /// The fit moved by an offset (IH, ID: the same at every pose) so that `newest` holds
    /// exactly: a sync says where the tube points now, and the mount must read that place
    /// right after it (ASCOM's, INDI's and LX200's sync; NINA's centring), not a compromise
    /// with earlier observations. The RMS is recomputed over `all`.
    fn holding(mut self, newest: &Observation, all: &[Observation], lat_deg: f64) -> Self {
        let want = self.model.to_mount(newest.sky, lat_deg);
        let dh = (newest.mount.ra_deg - want.ra_deg) * 3600.0;
        let dd = (newest.mount.dec_deg - want.dec_deg) * 3600.0;
        for (t, d) in [(Term::IH, dh), (Term::ID, dd)] {
            self.model.set(t, self.model.get(t) + d);
            match self.terms.iter_mut().find(|f| f.term == t) {
                Some(f) => f.value += d,
                None => self.terms.insert(
                    0,
                    FittedTerm {
                        term: t,
                        value: d,
                        sigma: 0.0,
                    },
                ),
            }
            self.undetermined.retain(|u| *u != t);
        }
        self.terms
            .sort_by_key(|f| Term::ALL.iter().position(|t| *t == f.term));
        let n = all.len().max(1) as f64;
        let sum: f64 = all
            .iter()
            .map(|o| o.miss_arcsec(&self.model, lat_deg).powi(2))
            .sum();
        self.rms_after_arcsec = (sum / n).sqrt();
        self
    }
}

/// Observations kept: the oldest go first (a night's syncs are far fewer).
pub const MAX_OBSERVATIONS: usize = 200;

impl PointingModel {
    /// Parse and check a model file's text.
    pub fn parse(text: &str) -> Result<Self, PointingError> {
        let m: PointingModel = serde_json::from_str(text)
            .map_err(|e| PointingError::Fit(format!("not a pointing model: {e}")))?;
        m.terms.validate()?;
        Ok(m)
    }

    pub fn to_json(&self) -> String {
        // A struct of numbers and enums always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Add an observation and refit, the newest holding exactly ([`Fit::holding`]). Where the
    /// earlier observations and the new one make no pointing model together (a test offset, a
    /// wrong solve long ago), the oldest are let go until they do: a sync is never refused
    /// because of an earlier one. Refused (nothing changes) only if the new observation alone
    /// is no model (an offset beyond [`MAX_TERM_ARCSEC`]).
    pub fn add(&mut self, obs: Observation, lat_deg: f64) -> Result<&Fit, PointingError> {
        let mut all = self.observations.clone();
        // A new solve where the axes were already observed replaces the old one (the latest
        // says where the tube points there; two contradicting each other at one pose would be
        // averaged). A client syncing back after a test offset (ConformU) gets its place back.
        all.retain(|o| {
            (o.mount.ra_deg - obs.mount.ra_deg).abs() > SUPERSEDE_DEG
                || (o.mount.dec_deg - obs.mount.dec_deg).abs() > SUPERSEDE_DEG
        });
        all.push(obs);
        if all.len() > MAX_OBSERVATIONS {
            all.remove(0);
        }
        let mut last_error = None;
        for start in 0..all.len() {
            let kept = &all[start..];
            let f = match fit(kept, lat_deg) {
                Ok(f) => f.holding(&obs, kept, lat_deg),
                Err(e) => {
                    last_error = Some(e);
                    continue;
                }
            };
            if let Err(e) = f.model.validate() {
                last_error = Some(e);
                continue;
            }
            self.terms = f.model;
            self.observations = kept.to_vec();
            return Ok(self.fit.insert(f));
        }
        Err(last_error.unwrap_or_else(|| PointingError::Fit("no observation".into())))
    }
}

/// Axis angles within this of an earlier observation's (both axes) replace it, deg.
pub const SUPERSEDE_DEG: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mount::PierSide;

    /// A sync at the pose of an earlier one replaces it: a 60′ test offset and the sync back
    /// leave the model where it was, not halfway.
    #[test]
    fn a_sync_at_the_same_pose_replaces_the_earlier_one() {
        let mount = AxisAngles::from_hadec(-15.0, 10.0, PierSide::West);
        let mut m = PointingModel::default();
        let off = AxisAngles::from_hadec(-15.0, 11.0, PierSide::West);
        m.add(Observation { mount, sky: off }, LAT).expect("fit");
        m.add(Observation { mount, sky: mount }, LAT).expect("fit");
        assert_eq!(m.observations.len(), 1);
        let back = m.terms.to_ideal(mount, LAT);
        assert!((back.dec_deg - mount.dec_deg).abs() < 1e-9, "{back:?}");
    }

    /// ConformU's sync test as it runs: sync 4 min of RA and 1° away from where the mount
    /// points, slew to the original place through the new model, sync back there, then sync on
    /// a target a few degrees on. Every sync is accepted and the mount reads the place just
    /// synced within 10″ (here: to a milliarcsecond).
    #[test]
    fn conformu_s_sync_sequence_holds_every_sync() {
        let mut m = PointingModel::default();
        let reads = |m: &PointingModel, mount: AxisAngles| m.terms.to_ideal(mount, LAT);
        let miss = |a: AxisAngles, b: AxisAngles| {
            ((a.ra_deg - b.ra_deg).powi(2) + (a.dec_deg - b.dec_deg).powi(2)).sqrt() * 3600.0
        };
        for (ha, dec, side) in [
            (-45.0, 7.5, PierSide::West),
            (45.0, 7.5, PierSide::East),
            (-135.0, 60.0, PierSide::West),
        ] {
            let here = AxisAngles::from_hadec(ha, dec, side);
            let mount = m.terms.to_mount(here, LAT);
            // Away: 4 min of RA (1°) and 1°.
            let away = AxisAngles::from_hadec(ha - 1.0, dec + 1.0, side);
            m.add(Observation { mount, sky: away }, LAT)
                .expect("sync away");
            assert!(miss(reads(&m, mount), away) < 0.001, "after the sync away");
            // The slew back goes through the new model: the axes move by the offset.
            let mount = m.terms.to_mount(here, LAT);
            m.add(Observation { mount, sky: here }, LAT)
                .expect("sync back");
            assert!(miss(reads(&m, mount), here) < 0.001, "after the sync back");
            // And on a target 3° on, where the mount stands after a GOTO to it.
            let target = AxisAngles::from_hadec(ha + 3.0, dec - 2.0, side);
            let mount = m.terms.to_mount(target, LAT);
            let solved = AxisAngles::from_hadec(ha + 3.0 + 0.01, dec - 2.0 - 0.005, side);
            m.add(Observation { mount, sky: solved }, LAT)
                .expect("sync on target");
            assert!(
                miss(reads(&m, mount), solved) < 0.001,
                "after the sync on target"
            );
            for t in [Term::CH, Term::NP, Term::MA, Term::ME, Term::TF, Term::DAF] {
                assert!(
                    m.terms.get(t).abs() < MAX_TERM_ARCSEC,
                    "{t:?} = {}",
                    m.terms.get(t)
                );
            }
        }
    }

    #[test]
    fn the_term_set_grows_with_the_observations() {
        for (n, most) in [
            (1, 2),
            (2, 2),
            (3, 4),
            (4, 4),
            (5, 5),
            (6, 6),
            (7, 6),
            (8, 8),
            (20, 8),
        ] {
            let f = fit(&observe(&truth(), &sky(n, 11)), LAT).expect("fit");
            assert!(f.terms.len() <= most, "{n} observations: {:?}", f.terms);
            assert_eq!(max_terms(n), most);
        }
        // Two syncs a degree apart fit an offset, not a 100 000″ NP.
        let a = AxisAngles::from_hadec(-30.0, 10.0, PierSide::West);
        let b = AxisAngles::from_hadec(-29.0, 11.0, PierSide::West);
        let off = |p: AxisAngles, d: f64| AxisAngles {
            dec_deg: p.dec_deg + d,
            ..p
        };
        let f = fit(
            &[
                Observation {
                    mount: a,
                    sky: off(a, 1.0),
                },
                Observation { mount: b, sky: b },
            ],
            LAT,
        )
        .expect("fit");
        let names: Vec<Term> = f.terms.iter().map(|t| t.term).collect();
        assert_eq!(names, [Term::IH, Term::ID]);
    }

    #[test]
    fn a_sync_contradicting_older_ones_is_accepted_and_holds() {
        let mut m = PointingModel::default();
        // Ten good syncs, then one 1.9° off (a wrong time, say) from where the model points.
        for o in observe(&truth(), &sky(10, 3)) {
            m.add(o, LAT).expect("good sync");
        }
        let here = AxisAngles::from_hadec(20.0, 30.0, PierSide::East);
        let mount = m.terms.to_mount(here, LAT);
        let wrong = AxisAngles::from_hadec(21.9, 30.0, PierSide::East);
        m.add(Observation { mount, sky: wrong }, LAT)
            .expect("accepted");
        let back = m.terms.to_ideal(mount, LAT);
        assert!((back.ra_deg - wrong.ra_deg).abs() * 3600.0 < 0.001);
        // An offset no model can be is still refused, and nothing changes.
        let before = m.clone();
        let far = AxisAngles::from_hadec(25.0, 30.0, PierSide::East);
        assert!(m.add(Observation { mount, sky: far }, LAT).is_err());
        assert_eq!(m, before);
    }

    const LAT: f64 = 4.6015;

    fn truth() -> PointingTerms {
        PointingTerms {
            ih: 300.0,
            id: -180.0,
            ch: 120.0,
            np: -60.0,
            ma: 150.0,
            me: -90.0,
            tf: 40.0,
            daf: -20.0,
        }
    }

    /// Stars spread over the sky: HA −75..75°, Dec −50..70°, both pier sides.
    fn sky(n: usize, seed: u64) -> Vec<AxisAngles> {
        let mut g = crate::noise::Gaussian::new(seed);
        let mut next = || g.uniform();
        (0..n)
            .map(|_| {
                let ha = -75.0 + 150.0 * next();
                let dec = -50.0 + 120.0 * next();
                let side = if ha < 0.0 {
                    PierSide::West
                } else {
                    PierSide::East
                };
                AxisAngles::from_hadec(ha, dec, side)
            })
            .collect()
    }

    fn observe(terms: &PointingTerms, sky: &[AxisAngles]) -> Vec<Observation> {
        sky.iter()
            .map(|s| Observation {
                mount: terms.to_mount(*s, LAT),
                sky: *s,
            })
            .collect()
    }

    #[test]
    fn a_perfect_mount_points_ideally() {
        let a = AxisAngles {
            ra_deg: 12.0,
            dec_deg: 34.0,
        };
        assert_eq!(PointingTerms::default().to_mount(a, LAT), a);
        assert!(PointingTerms::default().is_zero());
    }

    #[test]
    fn index_errors_are_offsets_and_the_inverse_undoes_the_model() {
        let t = PointingTerms {
            ih: 36.0,
            id: -72.0,
            ..Default::default()
        };
        let a = AxisAngles {
            ra_deg: -20.0,
            dec_deg: 40.0,
        };
        let m = t.to_mount(a, LAT);
        assert!((m.ra_deg - a.ra_deg - 0.01).abs() < 1e-12);
        assert!((m.dec_deg - a.dec_deg + 0.02).abs() < 1e-12);
        let full = truth();
        for s in sky(50, 3) {
            let back = full.to_ideal(full.to_mount(s, LAT), LAT);
            assert!(
                (back.ra_deg - s.ra_deg).abs() < 1e-9 && (back.dec_deg - s.dec_deg).abs() < 1e-9
            );
        }
    }

    #[test]
    fn collimation_changes_sign_across_the_flip_and_polar_misalignment_does_not() {
        // The same star (HA 0, Dec 30) from both sides of the pier.
        let east = AxisAngles::from_hadec(0.0, 30.0, PierSide::East);
        let west = AxisAngles::from_hadec(0.0, 30.0, PierSide::West);
        let ch = PointingTerms {
            ch: 100.0,
            ..Default::default()
        };
        let (he, _) = ch.correction(east, LAT);
        let (hw, _) = ch.correction(west, LAT);
        assert!(he > 0.0 && (he + hw).abs() < 1e-12, "{he} {hw}");
        let ma = PointingTerms {
            ma: 100.0,
            ..Default::default()
        };
        let (me_h, me_d) = ma.correction(east, LAT);
        let (mw_h, mw_d) = ma.correction(west, LAT);
        // Same on the sky: HA the same, Dec opposite in axis angle (past the pole).
        assert!((me_h - mw_h).abs() < 1e-12 && (me_d + mw_d).abs() < 1e-12);
    }

    #[test]
    fn twenty_stars_recover_every_term_of_an_exact_model() {
        let obs = observe(&truth(), &sky(20, 7));
        let f = fit(&obs, LAT).expect("fit");
        assert!(f.undetermined.is_empty(), "{:?}", f.undetermined);
        for t in Term::ALL {
            assert!(
                (f.model.get(t) - truth().get(t)).abs() < 1e-6,
                "{t:?}: {} vs {}",
                f.model.get(t),
                truth().get(t)
            );
        }
        assert!(f.rms_before_arcsec > 100.0 && f.rms_after_arcsec < 1e-6);
        for o in &obs {
            assert!(o.miss_arcsec(&f.model, LAT) < 1e-6);
        }
    }

    #[test]
    fn noisy_observations_give_terms_within_their_uncertainties() {
        let mut obs = observe(&truth(), &sky(40, 11));
        // ±2″ deterministic scatter.
        for (k, o) in obs.iter_mut().enumerate() {
            let e = ((k as f64) * 1.7).sin() * 2.0 / 3600.0;
            o.mount.ra_deg += e;
            o.mount.dec_deg -= e * 0.5;
        }
        let f = fit(&obs, LAT).expect("fit");
        for ft in &f.terms {
            let err = (ft.value - truth().get(ft.term)).abs();
            assert!(ft.sigma > 0.0 && err < 5.0 * ft.sigma + 1.0, "{ft:?}");
        }
        assert!(f.rms_after_arcsec < 3.0, "{}", f.rms_after_arcsec);
    }

    #[test]
    fn one_star_is_an_offset_and_few_stars_fit_only_what_they_can() {
        let obs = observe(&truth(), &sky(1, 5));
        let f = fit(&obs, LAT).expect("fit");
        let names: Vec<Term> = f.terms.iter().map(|t| t.term).collect();
        assert_eq!(names, [Term::IH, Term::ID]);
        assert!(f.rms_after_arcsec < 1e-6, "an offset absorbs one star");
        // Three stars at one declination cannot tell IH from CH from NP.
        let line: Vec<AxisAngles> = [-40.0, 0.0, 40.0]
            .iter()
            .map(|ha| AxisAngles::from_hadec(*ha, 20.0, PierSide::East))
            .collect();
        let f = fit(&observe(&truth(), &line), LAT).expect("fit");
        assert!(
            f.undetermined.contains(&Term::CH) || f.undetermined.contains(&Term::NP),
            "{f:?}"
        );
    }

    #[test]
    fn bad_models_are_refused() {
        assert!(fit(&[], LAT).is_err());
        let t = PointingTerms {
            tf: f64::NAN,
            ..Default::default()
        };
        assert!(t.validate().is_err());
        let t = PointingTerms {
            ih: 7200.5,
            ..Default::default()
        };
        assert!(matches!(
            t.validate(),
            Err(PointingError::OutOfRange("IH", _))
        ));
        assert_eq!(Term::parse("daf"), Some(Term::DAF));
        assert_eq!(Term::parse("XX"), None);
    }
}
