//! `wayfaster label IN.mcap --out OUT.mcap`: runs the receding-horizon estimator over a
//! recording's raw GNSS, IMU and command channels and writes a copy with a labels channel
//! (`/labels/traction`: per step t, pose, μ, ν, Δθ), the paper's self-supervised labels.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use nav::estimate::{GnssSample, Labeller, Measurement, RheConfig, RheEstimate};
use nav::geo::{Datum, LatLonAlt};
use nav::model::Command;

use crate::recording::{ChannelSpec, ExtraChannel, Recording, copy_adding_channels};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording to label (MCAP with /raw/gnss, /raw/imu and /raw/command).
    input: PathBuf,
    /// The labelled copy. Written to a temporary file beside it, renamed when complete.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    estimator: super::rhe::EstimatorArgs,
}

/// The labels channel.
pub const LABEL_TOPIC: &str = "/labels/traction";
pub const LABEL_SCHEMA: &str = "wayfaster.TractionLabel";
/// The reason every label of a recording without commands carries.
pub const NO_COMMANDS: &str = "no commands in the recording: mu and nu are not estimated";
/// The raw channels the labeller reads.
pub const RAW_TOPICS: [&str; 3] = ["/raw/gnss", "/raw/imu", "/raw/command"];

const LABEL_JSON_SCHEMA: &str = r#"{"type":"object","required":["t_ns","pose","mu","nu","dtheta_rad","ok"],"properties":{"t_ns":{"type":"integer"},"pose":{"type":"object","properties":{"x_m":{"type":"number"},"y_m":{"type":"number"},"yaw_rad":{"type":"number"}}},"lat_deg":{"type":"number"},"lon_deg":{"type":"number"},"mu":{"type":"number"},"nu":{"type":"number"},"dtheta_rad":{"type":"number"},"quality":{"type":"object"},"iterations":{"type":"integer"},"cost":{"type":"number"},"ok":{"type":"boolean"},"reason":{"type":"string"}}}"#;

#[derive(Debug, serde::Deserialize)]
struct RawGnss {
    t_ns: u64,
    lat_deg: f64,
    lon_deg: f64,
    /// 3×3 ENU covariance, row-major, m².
    #[serde(default)]
    covariance_enu_m2: Option<Vec<f64>>,
    /// Horizontal standard deviation, when the source reports it instead of a covariance.
    #[serde(default)]
    accuracy_m: Option<f64>,
}

#[derive(Debug, serde::Deserialize)]
struct RawImu {
    t_ns: u64,
    yaw_rad: f64,
}

#[derive(Debug, serde::Deserialize)]
struct RawCommand {
    t_ns: u64,
    v_mps: f64,
    omega_radps: f64,
}

/// Decodes one raw message into a measurement.
fn decode(topic: &str, data: &[u8]) -> anyhow::Result<(u64, Measurement)> {
    Ok(match topic {
        "/raw/gnss" => {
            let g: RawGnss = serde_json::from_slice(data)?;
            let covariance_m2 = match &g.covariance_enu_m2 {
                Some(c) if c.len() == 9 => Some([[c[0], c[1]], [c[3], c[4]]]),
                Some(c) => bail!("covariance_enu_m2 has {} values, want 9", c.len()),
                None => None,
            };
            let accuracy_m = match (g.accuracy_m, covariance_m2) {
                (Some(a), _) => a,
                (None, Some(c)) => c[0][0].max(c[1][1]).sqrt(),
                (None, None) => bail!("a fix needs covariance_enu_m2 or accuracy_m"),
            };
            let fix = GnssSample {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                accuracy_m,
            };
            (g.t_ns, Measurement::Gnss { fix, covariance_m2 })
        }
        "/raw/imu" => {
            let m: RawImu = serde_json::from_slice(data)?;
            (m.t_ns, Measurement::Yaw(m.yaw_rad))
        }
        _ => {
            let c: RawCommand = serde_json::from_slice(data)?;
            let cmd = Command {
                v_mps: c.v_mps,
                omega_radps: c.omega_radps,
            };
            (c.t_ns, Measurement::Command(cmd))
        }
    })
}

/// One label as the JSON message of the labels channel.
pub fn label_json(e: &RheEstimate) -> serde_json::Value {
    serde_json::json!({
        "t_ns": e.t_ns,
        "pose": {"x_m": e.pose.x_m, "y_m": e.pose.y_m, "yaw_rad": e.pose.yaw_rad},
        "lat_deg": e.lat_deg,
        "lon_deg": e.lon_deg,
        "mu": e.traction.mu,
        "nu": e.traction.nu,
        "dtheta_rad": e.compass_offset_rad,
        "quality": e.quality,
        "iterations": e.iterations,
        "cost": e.cost,
        "ok": e.ok,
        "reason": e.reason,
    })
}

/// What labelling one recording did.
#[derive(Debug, Clone, Copy)]
pub struct LabelSummary {
    /// Raw messages the estimator read.
    pub raw_messages: usize,
    pub labels: usize,
    /// Labels flagged not ok.
    pub failed: usize,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let s = label_recording(&args.input, &args.out, &args.estimator.config(), true)?;
    println!(
        "labelled {} raw messages into {} labels on {LABEL_TOPIC} ({} flagged not ok) in \
         {:.2} s; wrote {}",
        s.raw_messages,
        s.labels,
        s.failed,
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

/// Labels the recording `input` into the copy `out` (written beside it under a temporary name
/// and renamed when complete, so `out` is whole or absent). `bar` shows a progress bar for a
/// long drive; a caller that labels many recordings at once shows its own.
pub fn label_recording(
    input: &Path,
    out: &Path,
    config: &RheConfig,
    bar: bool,
) -> anyhow::Result<LabelSummary> {
    label_opened(&Recording::open(input)?, out, config, bar)
}

/// [`label_recording`] of a recording already read, for a caller that looked at it first.
pub fn label_opened(
    recording: &Recording,
    out: &Path,
    config: &RheConfig,
    bar: bool,
) -> anyhow::Result<LabelSummary> {
    let input = recording.path();
    if recording.channels().contains_key(LABEL_TOPIC) {
        bail!(
            "{}: already has a {LABEL_TOPIC} channel; label the original recording",
            input.display()
        );
    }
    let raw = recording.messages_in_time_order(&RAW_TOPICS);
    if raw.is_empty() {
        bail!(
            "{}: no messages on {} (was it recorded with the raw channels?)",
            input.display(),
            RAW_TOPICS.join(", ")
        );
    }
    let mut measurements = Vec::with_capacity(raw.len());
    for m in &raw {
        let topic = m.channel.topic.as_str();
        let decoded = decode(topic, &m.data).with_context(|| {
            format!(
                "{}: {topic} message at log time {} ns",
                input.display(),
                m.log_time
            )
        })?;
        measurements.push((topic, decoded));
    }
    // Sensor time order (the log time is when the message was recorded).
    measurements.sort_by_key(|(_, (t, _))| *t);
    let first_fix = measurements.iter().find_map(|(_, (_, m))| match m {
        Measurement::Gnss { fix, .. } if fix.accuracy_m <= config.max_gnss_accuracy_m => Some(*fix),
        _ => None,
    });
    let Some(first_fix) = first_fix else {
        bail!(
            "{}: no GNSS fix with accuracy within {} m, so there is nothing to anchor the estimate",
            input.display(),
            config.max_gnss_accuracy_m
        );
    };
    let datum = Datum::new(LatLonAlt::new(first_fix.lat_deg, first_fix.lon_deg, 0.0)?)?;
    let mut labeller = Labeller::new(config.clone(), datum)?;
    let bar = if bar {
        super::rhe::progress_bar(measurements.len())
    } else {
        indicatif::ProgressBar::hidden()
    };
    for (i, (topic, (t_ns, m))) in measurements.iter().enumerate() {
        labeller
            .push(*t_ns, *m)
            .map_err(|e| anyhow!("{}: {topic} message at t = {t_ns} ns: {e}", input.display()))?;
        if i % 1000 == 0 {
            bar.set_position(i as u64);
        }
    }
    let mut labels = labeller.finish()?;
    bar.finish_and_clear();
    let commands = raw
        .iter()
        .filter(|m| m.channel.topic == "/raw/command")
        .count();
    if commands == 0 {
        // Pose and heading come from GNSS and the IMU alone; traction needs the commanded
        // speeds, so the labels say they carry none rather than the estimator's prior.
        eprintln!(
            "warning: {}: no messages on /raw/command (the drive recorded no commands, say only \
             /joy): the labels place the drive (pose, Δθ) but carry no traction; every label is \
             marked ok = false",
            input.display()
        );
        for e in &mut labels {
            e.ok = false;
            e.reason = Some(NO_COMMANDS.to_owned());
        }
    }
    let messages = labels
        .iter()
        .map(|e| (e.t_ns, label_json(e).to_string().into_bytes()))
        .collect();
    let extra = ExtraChannel {
        spec: ChannelSpec::json(LABEL_TOPIC, LABEL_SCHEMA, LABEL_JSON_SCHEMA),
        messages,
    };
    copy_adding_channels(recording, out, &[extra])?;
    Ok(LabelSummary {
        raw_messages: measurements.len(),
        labels: labels.len(),
        failed: labels.iter().filter(|e| !e.ok).count(),
    })
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use super::*;
    use crate::recording::{Recorder, RecorderConfig, SessionInfo};
    use nav::estimate::synth::{SynthSpec, synthesize, weave};
    use nav::model::Traction;

    /// Records a synthetic drive on the raw channels, labels it and returns the error text or
    /// the label messages, plus the output path and the folder that holds both.
    fn check(
        tamper: impl Fn(usize, &str, &mut serde_json::Value),
    ) -> (
        Result<Vec<serde_json::Value>, String>,
        PathBuf,
        tempfile::TempDir,
    ) {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("in.mcap");
        let spec = SynthSpec {
            duration_s: 20.0,
            ..SynthSpec::default()
        };
        let log = synthesize(&spec, weave(1.0, 0.5, 8.0), |_| Traction {
            mu: 0.6,
            nu: 0.9,
        })
        .unwrap();
        let mut rec =
            Recorder::create(&src, &SessionInfo::default(), RecorderConfig::default()).unwrap();
        let ids: Vec<u16> = [
            "wayfaster.RawGnss",
            "wayfaster.RawImu",
            "wayfaster.RawCommand",
        ]
        .iter()
        .zip(RAW_TOPICS)
        .map(|(schema, topic)| {
            rec.add_channel(&ChannelSpec::json(topic, schema, "{}"))
                .unwrap()
        })
        .collect();
        let t0 = Instant::now();
        for (i, r) in log.rows.iter().enumerate() {
            let t_ns = (r.t_s * 1e9).round() as u64;
            let g = r.gnss.unwrap();
            let var = g.accuracy_m * g.accuracy_m;
            let mut msgs = [
                serde_json::json!({"t_ns": t_ns, "lat_deg": g.lat_deg, "lon_deg": g.lon_deg,
                    "alt_m": 0.0, "covariance_enu_m2": [var, 0, 0, 0, var, 0, 0, 0, 1.0]}),
                serde_json::json!({"t_ns": t_ns, "roll_rad": 0.0, "pitch_rad": 0.0,
                    "yaw_rad": r.yaw_rad.unwrap()}),
                serde_json::json!({"t_ns": t_ns, "v_mps": r.command.v_mps,
                    "omega_radps": r.command.omega_radps}),
            ];
            for (k, m) in msgs.iter_mut().enumerate() {
                tamper(i, RAW_TOPICS[k], m);
                let bytes = m.to_string().into_bytes();
                rec.write(ids[k], t_ns, &bytes, t0 + Duration::from_nanos(t_ns))
                    .unwrap();
            }
        }
        rec.finish().unwrap();
        let out = dir.path().join("out.mcap");
        let args = Args {
            input: src,
            out: out.clone(),
            estimator: super::super::rhe::EstimatorArgs::default(),
        };
        let res = main(&args).map_err(|e| format!("{e:#}")).map(|()| {
            let copy = Recording::open(&out).unwrap();
            copy.messages_in_time_order(&[LABEL_TOPIC])
                .iter()
                .map(|m| serde_json::from_slice(&m.data).unwrap())
                .collect()
        });
        (res, out, dir)
    }

    #[test]
    fn a_recording_gets_a_labels_channel() {
        let (res, out, _dir) = check(|_, _, _| {});
        let labels = res.unwrap();
        assert_eq!(labels.len(), 201);
        let last = labels.last().unwrap();
        let mu = last["mu"].as_f64().unwrap();
        assert!((mu - 0.6).abs() < 0.05, "{last}");
        assert_eq!(last["ok"], true);
        let copy = Recording::open(&out).unwrap();
        assert!(copy.is_complete());
        assert_eq!(copy.messages_in_time_order(&RAW_TOPICS).len(), 3 * 201);
    }

    #[test]
    fn bad_recordings_are_refused_with_the_time_and_no_output() {
        let (res, out, _dir) = check(|i, topic, m| {
            if i == 50 && topic == "/raw/imu" {
                m["yaw_rad"] = serde_json::json!("north");
            }
        });
        let err = res.unwrap_err();
        assert!(
            err.contains("/raw/imu message at log time 5000000000 ns"),
            "{err}"
        );
        assert!(!out.exists());
        let (res, out, _dir) = check(|i, topic, m| {
            if i == 70 && topic == "/raw/command" {
                m["t_ns"] = serde_json::json!(1u64 << 63);
            }
        });
        let err = res.unwrap_err();
        assert!(err.contains("does not fit"), "{err}");
        assert!(!out.exists());
    }
}
