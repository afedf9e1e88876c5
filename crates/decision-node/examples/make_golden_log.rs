//! Writes the golden-log fixture (`decision_node::golden`, the named
//! regression `replay_golden_log`): `cargo run --release -p decision-node
//! --example make_golden_log -- tests/fixtures/golden-log` (what
//! `tests/fixtures/make_golden_log.sh` runs). Prints the log's inspect summary.

fn main() -> anyhow::Result<()> {
    let dir = std::env::args().nth(1).unwrap_or_else(|| "tests/fixtures/golden-log".into());
    let summary = decision_node::golden::write(std::path::Path::new(&dir))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
