//! `decision-node`: run, replay, inspect, bench, soak, layout, schemas (see the crate README).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use decision_node::bench::{BenchOptions, bench};
use decision_node::ipc::{ServeOptions, serve};
use decision_node::log::read_log;
use decision_node::replay::{inspect, replay};
use decision_node::soak::{SoakOptions, soak};
use decision_node::{Bundle, NodeConfig};

#[derive(Parser)]
#[command(name = "decision-node", version, about = "The outcome-bottleneck decision node (Algorithm 2) over iceoryx2")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve decisions until SIGTERM/SIGINT, logging everything to MCAP.
    Run {
        /// The exported bundle folder.
        #[arg(long)]
        bundle: PathBuf,
        /// The node config (TOML); defaults apply without it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Calibration file instead of BUNDLE/calibration.json.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Overrides node.prefix.
        #[arg(long)]
        prefix: Option<String>,
        /// Overrides node.seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Overrides node.log.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Overrides node.threads.
        #[arg(long)]
        threads: Option<usize>,
        /// Busy-poll instead of sleeping on the WaitSet.
        #[arg(long)]
        spin: bool,
    },
    /// Re-execute a log's inputs and compare every output bit for bit
    /// (exit 0 identical, 1 divergence, 2 error).
    Replay {
        /// The MCAP log.
        log: PathBuf,
        /// The bundle the log was written with.
        #[arg(long)]
        bundle: PathBuf,
        /// Calibration file instead of BUNDLE/calibration.json.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Scoring threads (the result does not depend on it).
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Replay the readable part of a log that lacks its summary (after a kill).
        #[arg(long)]
        allow_truncated: bool,
    },
    /// Summarise a log: verdicts, rejects, coverage, latency percentiles.
    Inspect {
        /// The MCAP log.
        log: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Latency percentiles in process and over iceoryx2.
    Bench {
        /// The bundle (default: tests/fixtures/bundle-tiny).
        #[arg(long, default_value = "tests/fixtures/bundle-tiny")]
        bundle: PathBuf,
        /// Node config to start from.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Latent samples K.
        #[arg(long, default_value_t = 32)]
        k: usize,
        /// Candidates N_a.
        #[arg(long, default_value_t = 8)]
        n_a: usize,
        /// In-process decisions.
        #[arg(long, default_value_t = 2000)]
        n: usize,
        /// Round trips over iceoryx2 (0 skips).
        #[arg(long, default_value_t = 1000)]
        ipc_n: usize,
        /// Scoring threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Busy-poll in node and client.
        #[arg(long)]
        spin: bool,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Soak test: start `run` as a child and drive it at a fixed rate with a
    /// realistic mix; report RSS, log size, per-minute latency and counts
    /// (exit 0 when every check passes, 1 when one fails).
    Soak {
        /// The bundle (default: tests/fixtures/bundle-tiny).
        #[arg(long, default_value = "tests/fixtures/bundle-tiny")]
        bundle: PathBuf,
        /// Node config to start from (its prefix and log are replaced).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Minutes of traffic.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Seconds of traffic instead of minutes.
        #[arg(long)]
        seconds: Option<f64>,
        /// Latents (decisions) per second.
        #[arg(long, default_value_t = 500.0)]
        rate: f64,
        /// The node's MCAP log.
        #[arg(long, default_value = "runs/soak/decisions.mcap")]
        log: PathBuf,
        /// Write the JSON report here too.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Fraction of malformed latents and feedback.
        #[arg(long, default_value_t = 0.03)]
        malformed: f64,
        /// Fraction of acted decisions that get feedback.
        #[arg(long, default_value_t = 0.9)]
        feedback: f64,
        /// Fraction of that feedback sent as PROBE feedback.
        #[arg(long, default_value_t = 0.3)]
        probe: f64,
        /// Seed of the traffic mix.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// RSS and log-size sampling period, seconds.
        #[arg(long, default_value_t = 5.0)]
        sample_s: f64,
        /// Keep the log (it is removed after a passing soak otherwise).
        #[arg(long)]
        keep_log: bool,
    },
    /// Print the message layout (the content of schemas/messages.layout.json).
    Layout,
    /// The log channels' JSON Schemas, derived from the record types: print
    /// them (one JSON object by schema name), `--check DIR` that DIR's
    /// `ob.log.*.v1.json` files are current (exit 1 naming each drifted file),
    /// or `--write DIR` them.
    Schemas {
        /// Compare the files in this folder with the derived schemas.
        #[arg(long, value_name = "DIR", conflicts_with = "write")]
        check: Option<PathBuf>,
        /// Write the derived schemas into this folder.
        #[arg(long, value_name = "DIR")]
        write: Option<PathBuf>,
    },
}

fn load_config(path: Option<&PathBuf>) -> Result<NodeConfig> {
    Ok(match path {
        Some(p) => NodeConfig::read(p)?,
        None => NodeConfig::default(),
    })
}

fn quiet_iceoryx() {
    if std::env::var_os("IOX2_LOG_LEVEL").is_none() {
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    }
}

fn real_main() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Run { bundle, config, calibration, prefix, seed, log, threads, spin } => {
            quiet_iceoryx();
            let mut cfg = load_config(config.as_ref())?;
            let cfg_name = config.clone().unwrap_or_else(|| PathBuf::from("(defaults)"));
            if let Some(p) = prefix {
                cfg.node.prefix = p;
            }
            if let Some(s) = seed {
                cfg.node.seed = s;
            }
            if let Some(l) = log {
                cfg.node.log = l;
            }
            if let Some(t) = threads {
                cfg.node.threads = t;
            }
            cfg.node.spin |= spin;
            cfg.validate(&cfg_name)?;
            let mut bundle = Bundle::load(&bundle, calibration.as_deref())
                .with_context(|| format!("refusing bundle {}", bundle.display()))?;
            // a head conditioned on the gripper decides for the node's gripper (issue 19)
            bundle.apply_gripper(&mut cfg, &cfg_name).with_context(|| format!("refusing {}", cfg_name.display()))?;
            // `decision.tau_u = "bundle"` needs the bundle's sensing.json: refused before serving.
            cfg.clone().resolve(&bundle).with_context(|| format!("refusing {}", cfg_name.display()))?;
            serve(&bundle, cfg, ServeOptions { stop: None, announce: true, collect_latencies: false })?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay { log, bundle, calibration, threads, allow_truncated } => {
            let contents = read_log(&log)?;
            if let Some(t) = &contents.truncated {
                if !allow_truncated {
                    bail!(
                        "{}: the log is truncated ({t}); pass --allow-truncated to replay its readable part",
                        log.display()
                    );
                }
                eprintln!("warning: {}: {t}; replaying the readable part", log.display());
            }
            let bundle = Bundle::load(&bundle, calibration.as_deref())
                .with_context(|| format!("refusing bundle {}", bundle.display()))?;
            let report = replay(&contents, &bundle, threads.max(1))?;
            match report.divergence {
                None => {
                    println!(
                        "replay identical: {} inputs, {} outputs compared bit for bit ({} threads)",
                        report.inputs, report.compared, threads
                    );
                    Ok(ExitCode::SUCCESS)
                }
                Some(d) => {
                    println!("replay diverged after {} identical outputs: {d}", report.compared);
                    Ok(ExitCode::from(1))
                }
            }
        }
        Command::Inspect { log, json } => {
            let contents = read_log(&log)?;
            let summary = inspect(&contents);
            if json {
                println!("{summary}");
            } else {
                print_summary(&summary);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { bundle, config, k, n_a, n, ipc_n, threads, spin, json } => {
            quiet_iceoryx();
            let mut cfg = load_config(config.as_ref())?;
            let mut bundle =
                Bundle::load(&bundle, None).with_context(|| format!("refusing bundle {}", bundle.display()))?;
            let cfg_name = config.clone().unwrap_or_else(|| PathBuf::from("(default config)"));
            bundle.apply_gripper(&mut cfg, &cfg_name).with_context(|| format!("refusing {}", cfg_name.display()))?;
            let report = bench(&bundle, &cfg, &BenchOptions { k, n_a, n, threads, ipc_n, spin })?;
            if json {
                println!("{report}");
            } else {
                println!("{}", serde_json::to_string_pretty(&report)?);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Soak {
            bundle,
            config,
            minutes,
            seconds,
            rate,
            log,
            json,
            malformed,
            feedback,
            probe,
            seed,
            sample_s,
            keep_log,
        } => {
            quiet_iceoryx();
            if !(rate > 0.0 && rate.is_finite()) {
                bail!("--rate must be positive, got {rate}");
            }
            let opts = SoakOptions {
                node_bin: std::env::current_exe().context("the decision-node binary")?,
                bundle,
                config: load_config(config.as_ref())?,
                seconds: seconds.unwrap_or(60.0 * minutes),
                rate,
                log: log.clone(),
                malformed,
                feedback,
                probe,
                seed,
                sample_every: std::time::Duration::from_secs_f64(sample_s.max(0.1)),
                progress: true,
            };
            let report = soak(&opts)?;
            let text = serde_json::to_string(&report)?;
            println!("{text}");
            if let Some(path) = json {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
                }
                std::fs::write(&path, format!("{}\n", serde_json::to_string_pretty(&report)?))
                    .with_context(|| path.display().to_string())?;
            }
            let pass = report["pass"] == true;
            if pass && !keep_log {
                let _ = std::fs::remove_file(&log);
            }
            eprintln!("soak {}: checks {}", if pass { "passed" } else { "FAILED" }, report["checks"]);
            Ok(if pass { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
        Command::Layout => {
            println!("{}", serde_json::to_string_pretty(&decision_node::msg::layout())?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Schemas { check, write } => {
            use decision_node::log::Channel;
            use decision_node::schema;
            if let Some(dir) = write {
                schema::write_dir(&dir)?;
                println!("wrote {} schemas to {}", Channel::ALL.len(), dir.display());
                return Ok(ExitCode::SUCCESS);
            }
            if let Some(dir) = check {
                let problems = schema::check_dir(&dir);
                if problems.is_empty() {
                    println!("{} schemas in {} are current", Channel::ALL.len(), dir.display());
                    return Ok(ExitCode::SUCCESS);
                }
                for p in &problems {
                    eprintln!("decision-node: schema drift: {p}");
                }
                eprintln!("{}", schema::REWRITE_HINT);
                return Ok(ExitCode::from(1));
            }
            let all: serde_json::Map<String, serde_json::Value> =
                Channel::ALL.iter().map(|&c| (schema::name(c).to_string(), schema::schema(c))).collect();
            println!("{}", serde_json::to_string_pretty(&all)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn print_summary(s: &serde_json::Value) {
    let get = |p: &str| s.pointer(p).map_or_else(|| "-".to_string(), |v| v.to_string());
    println!("log            {}", get("/file"));
    println!("complete       {}  {}", get("/complete"), s.get("truncated").and_then(|t| t.as_str()).unwrap_or(""));
    println!("messages       {}", get("/messages"));
    println!("prefix/seed/K  {} / {} / {}", get("/prefix"), get("/seed"), get("/k"));
    println!("latents        {}", get("/latents"));
    println!(
        "verdicts       act {}  abstain {}  sense {}  rejected {}",
        get("/verdicts/act"),
        get("/verdicts/abstain"),
        get("/verdicts/sense"),
        get("/verdicts/rejected")
    );
    println!("act rate       {}", get("/act_rate"));
    println!("abstention     {}", get("/abstention_rate"));
    println!("feedback       {} ({} applied)", get("/feedback"), get("/feedback_applied"));
    println!("coverage       {}  (empirical, executed actions)", get("/empirical_coverage"));
    println!("success (act)  {}", get("/success_rate_when_acting"));
    println!("alpha_t last   {}", get("/alpha_t_last"));
    println!(
        "sensing        enabled {}  probe updates {}  re-assimilations {}  decisions on persisted latents {}",
        get("/sensing_enabled"),
        get("/probe_updates"),
        get("/reassimilations"),
        get("/decisions_on_persisted_latents")
    );
    println!("rejects        {}", get("/rejects"));
    println!(
        "delivery       undelivered {} ({} messages; subscriber buffers full)  totals {}",
        get("/delivery/undelivered"),
        get("/delivery/undelivered_messages"),
        get("/delivery/totals")
    );
    println!(
        "latency (us)   p50 {}  p90 {}  p99 {}  max {}  (receive to publish, n = {})",
        get("/latency_recv_to_publish/p50_us"),
        get("/latency_recv_to_publish/p90_us"),
        get("/latency_recv_to_publish/p99_us"),
        get("/latency_recv_to_publish/max_us"),
        get("/latency_recv_to_publish/n")
    );
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("decision-node: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
