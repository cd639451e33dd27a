//! Cross-crate tests live in this package's test targets (`tests/*.rs`); the library holds only
//! what several of them share.

/// The plain `main` of a `harness = false` test target (whose binary must also run roles):
/// runs each of `tests` whose name contains the first non-flag argument, prints one line per
/// test and a summary, and exits with status 1 if one failed. Skips every test, saying so,
/// where there is no usable shared memory.
pub fn run_named_tests(args: &[String], tests: &[(&str, fn())]) {
    if ipc::services::check_shared_memory().is_err() {
        println!("skipping: no usable /dev/shm on this machine");
        println!("0 passed, 0 failed");
        return;
    }
    let filter = args.iter().skip(1).find(|a| !a.starts_with('-'));
    let (mut passed, mut failed) = (0, 0);
    for &(name, test) in tests {
        if filter.is_some_and(|f| !name.contains(f.as_str())) {
            continue;
        }
        let start = std::time::Instant::now();
        let ok = std::panic::catch_unwind(test).is_ok();
        println!(
            "test {name} ... {} ({:.1} s)",
            if ok { "ok" } else { "FAILED" },
            start.elapsed().as_secs_f64()
        );
        if ok {
            passed += 1;
        } else {
            failed += 1;
        }
    }
    println!("{passed} passed, {failed} failed");
    if failed > 0 {
        std::process::exit(1);
    }
}
