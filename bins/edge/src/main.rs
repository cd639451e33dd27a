//! `edge`: the edgeslam2 edge server. Listens for agents on a zenoh endpoint, keeps each
//! agent's map as it arrives, answers map requests, and stops cleanly on SIGINT / SIGTERM
//! (writing the maps and statistics into the state directory, if one is set).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use edge_server::{EdgeConfig, EdgeServer};

#[derive(Parser, Debug)]
#[command(name = "edge", about = "edgeslam2 edge server")]
struct Args {
    /// Endpoint to listen on (tcp/HOST:PORT or tls/HOST:PORT); overrides the config file.
    #[arg(long)]
    listen: Option<String>,
    /// TOML configuration: listen, max_message_bytes, agents (id/user/password), tls,
    /// state_dir, zenoh (extra settings).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where applied messages are logged and maps written on shutdown; overrides the config.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Print per-agent statistics every this many seconds (0: only at shutdown).
    #[arg(long, default_value_t = 10.0)]
    stats_every: f64,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Compare two stored maps (`agent-<id>-map-<m>.es2m` of two state directories): prints
    /// the differences as JSON; exit status 1 if their keyframe or point ids or observations
    /// differ.
    Diff { a: PathBuf, b: PathBuf },
}

fn diff(a: &std::path::Path, b: &std::path::Path) -> anyhow::Result<bool> {
    let read = |path: &std::path::Path| -> anyhow::Result<map_codec::Submap> {
        let bytes =
            std::fs::read(path).with_context(|| format!("reading map {}", path.display()))?;
        map_codec::decode(&bytes).with_context(|| format!("decoding map {}", path.display()))
    };
    let comparison = edge_server::compare::compare_maps(&read(a)?, &read(b)?);
    println!("{}", serde_json::to_string_pretty(&comparison)?);
    Ok(comparison.same_ids())
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() -> anyhow::Result<()> {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        let previous =
            unsafe { libc::signal(signal, on_signal as *const () as libc::sighandler_t) };
        if previous == libc::SIG_ERR {
            anyhow::bail!("cannot install the handler of signal {signal}");
        }
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(Command::Diff { a, b }) = &args.command {
        if diff(a, b)? {
            return Ok(());
        }
        std::process::exit(1);
    }
    let mut config = match &args.config {
        Some(path) => EdgeConfig::from_file(path)?,
        None => EdgeConfig::default(),
    };
    if let Some(listen) = args.listen {
        config.listen = listen;
    }
    if let Some(dir) = args.state_dir {
        config.state_dir = Some(dir);
    }
    install_signal_handlers()?;
    let mut server = EdgeServer::start(config.clone())
        .with_context(|| format!("starting the edge on {}", config.listen))?;
    println!("edge: listening on {}", server.endpoint());
    if !config.agents.is_empty() {
        println!(
            "edge: {} agents allowed, each on its own slam/agent/<id>/** keys",
            config.agents.len()
        );
    }
    let mut last_stats = Instant::now();
    while !STOP.load(Ordering::SeqCst) {
        server.serve_once(Duration::from_millis(50))?;
        if args.stats_every > 0.0 && last_stats.elapsed().as_secs_f64() >= args.stats_every {
            last_stats = Instant::now();
            for (id, s) in server.sessions() {
                eprintln!(
                    "edge: agent {id}: {} messages, {} keyframes, {} points, {} rejected",
                    s.stats.messages,
                    s.n_keyframes(),
                    s.n_points(),
                    s.stats.rejected + s.stats.payload_errors
                );
            }
        }
    }
    println!("edge: stopping");
    server.write_state()?;
    println!("{}", serde_json::to_string_pretty(&server.stats_json())?);
    server.close()?;
    Ok(())
}
