//! A run's configuration reconciled with the dataset it trains on: what a
//! dataset action means is the dataset's, not the preset's.

use std::path::Path;

use equirl_data::DatasetMeta;

use crate::config::{RunConfig, load_config, name_of};
use crate::eval::sim_env_config;
use crate::run::RunError;

/// Resolves a run's configuration against the dataset it trains on.
///
/// The task, observation size and rotation step (`drot`, which fixes what a
/// dataset action means) are the dataset's: where an embedded preset says
/// otherwise the dataset's value replaces it (with a note), but a value set
/// explicitly — by an override, or anywhere in a config file given by path —
/// that disagrees is an error naming both. Other collection settings that
/// differ (time limit, finger model) only give a note: they concern the
/// evaluation environment, which the config defines.
pub fn resolve_config(
    source: &str,
    overrides: &[String],
    meta: &DatasetMeta,
    dataset_path: &Path,
) -> Result<(RunConfig, Vec<String>), RunError> {
    let mut config = load_config(source, overrides)?;
    let from_file = source.contains(['/', '\\']) || source.ends_with(".toml");
    let explicit = |key: &str| {
        from_file
            || overrides
                .iter()
                .any(|o| o.split_once('=').is_some_and(|(k, _)| k.trim() == key))
    };
    let mut notes = Vec::new();
    let mut reconcile = |key: &'static str, config_value: String, dataset_value: String| {
        if config_value == dataset_value {
            Ok(false)
        } else if explicit(key) {
            Err(RunError::DatasetMismatch {
                key,
                config: config_value,
                dataset: dataset_value,
                path: dataset_path.to_path_buf(),
            })
        } else {
            notes.push(format!(
                "{key} = {dataset_value} from the dataset (preset `{source}` has {config_value})"
            ));
            Ok(true)
        }
    };
    let dataset_task = meta.task;
    if reconcile(
        "env.task",
        name_of(&config.env.task),
        name_of(&dataset_task),
    )? {
        config.env.task = dataset_task;
    }
    if reconcile(
        "env.obs_size",
        config.env.obs_size.to_string(),
        meta.obs_size.to_string(),
    )? {
        config.env.obs_size = meta.obs_size;
    }
    if reconcile(
        "env.view",
        config.env.view.name().to_string(),
        meta.view.name().to_string(),
    )? {
        config.env.view = meta.view;
    }
    let collected = &meta.env_config;
    // The simulator keeps drot in f32: compare at that precision.
    if let Some(drot) = collected.get("drot").and_then(|v| v.as_f64())
        && reconcile(
            "env.drot",
            (config.env.drot as f32).to_string(),
            (drot as f32).to_string(),
        )?
    {
        config.env.drot = drot;
    }
    let eval_env = sim_env_config(&config.env);
    if let Some(steps) = collected.get("max_steps").and_then(|v| v.as_u64())
        && steps != u64::from(eval_env.max_steps)
    {
        notes.push(format!(
            "the dataset was collected with a {steps}-step time limit; evaluation uses \
             env.max_steps = {}",
            eval_env.max_steps
        ));
    }
    if let Some(model) = collected.get("finger_model").and_then(|v| v.as_str())
        && model != name_of(&config.env.finger_model)
    {
        notes.push(format!(
            "the dataset was collected with {model} fingers; evaluation uses {}",
            name_of(&config.env.finger_model)
        ));
    }
    config.validate()?;
    eval_env.validate()?;
    Ok((config, notes))
}
