//! Every shipped config loads and validates with the loader its command uses, and every file
//! an eval config names (scenarios, DKF-UI and fusion configs, checkpoints) is there and
//! loads: a typo in a shipped config fails here, not in a user's `reproduce`.

use roadsense::estimators::dkf_ui::DkfUiConfig;
use roadsense::estimators::fusion::Fusion;
use roadsense::eval::run::{EvalConfig, Loaded, case_config, load_estimators};
use std::path::{Path, PathBuf};

fn jsons(folder: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(folder);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no configs in {}", dir.display());
    files
}

fn ok<T>(path: &Path, r: roadsense::Result<T>) -> T {
    r.unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_shipped_simulation_data_train_search_and_filter_config_loads() {
    for p in jsons("sim") {
        ok(&p, roadsense::sim::SimConfig::load(&p));
    }
    for p in jsons("data") {
        ok(&p, roadsense::dataset::DataConfig::load(&p));
    }
    for p in jsons("train") {
        ok(&p, roadsense::train::TrainConfig::load(&p));
    }
    for p in jsons("search") {
        ok(&p, roadsense::train::search::SearchConfig::load(&p));
    }
    for p in jsons("dkfui") {
        ok(&p, DkfUiConfig::load(&p));
    }
    for p in jsons("fusion") {
        ok(&p, Fusion::load(&p));
    }
    for p in jsons("readout") {
        ok(
            &p,
            roadsense::estimators::wheelbase::WheelbaseConfig::load(&p),
        );
    }
    // The compiled-in default is the file.
    let (file, _) = DkfUiConfig::load(&jsons("dkfui")[0].with_file_name("default.json")).unwrap();
    assert_eq!(file, DkfUiConfig::strongest());
}

#[test]
fn every_shipped_eval_config_finds_its_scenarios_and_estimators() {
    for p in jsons("eval") {
        let config = ok(&p, EvalConfig::load(&p));
        for case in &config.cases {
            ok(&p, case_config(&config, &p, case, config.seeds[0]));
        }
        for (label, loaded) in ok(&p, load_estimators(&config, &p, None)) {
            if let Loaded::Missing(why) = loaded {
                panic!("{}: estimator `{label}` is missing: {why}", p.display());
            }
        }
    }
}
