//! `capstep-recorder --out FILE.mcap [--meta KEY=VALUE ...]`: records every topic of the bus the
//! launcher named in the environment until SIGINT or SIGTERM, then writes the summary and prints
//! one JSON line per topic with what was recorded and what was missing.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig};
use capstep_recorder::Recorder;

/// How often the recorder drains its subscribers.
const POLL: Duration = Duration::from_millis(5);
/// How often it closes an MCAP chunk: the most a `kill -9` can lose.
const CHUNK: Duration = Duration::from_secs(1);

fn run() -> Result<(), String> {
    let mut out = None;
    let mut meta = BTreeMap::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = Some(args.next().ok_or("--out needs a file")?),
            "--meta" => {
                let kv = args.next().ok_or("--meta needs KEY=VALUE")?;
                let (k, v) = kv.split_once('=').ok_or("--meta needs KEY=VALUE")?;
                meta.insert(k.to_string(), v.to_string());
            }
            other => return Err(format!("unexpected argument {other}")),
        }
    }
    let out = out.ok_or("usage: capstep-recorder --out FILE.mcap [--meta KEY=VALUE ...]")?;
    let cfg =
        BusConfig::from_env().ok_or("no bus in the environment: start it with capstep launch")?;
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    let bus = Bus::open(&cfg, "recorder").map_err(|e| e.to_string())?;
    let file = std::fs::File::create(&out).map_err(|e| format!("{out}: {e}"))?;
    let mut rec =
        Recorder::new(&bus, std::io::BufWriter::new(file), &meta).map_err(|e| e.to_string())?;
    let mut last_chunk = Instant::now();
    while bus.wait(POLL) {
        rec.poll().map_err(|e| e.to_string())?;
        if last_chunk.elapsed() >= CHUNK {
            rec.flush_chunk().map_err(|e| e.to_string())?;
            last_chunk = Instant::now();
        }
    }
    let (report, _) = rec.finish().map_err(|e| e.to_string())?;
    for r in report {
        println!("{}", serde_json::to_string(&r).map_err(|e| e.to_string())?);
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("capstep-recorder: {e}");
            ExitCode::FAILURE
        }
    }
}
