use std::fs;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::episode::{SIDE_DEPTH_MAX, SIDE_DEPTH_MIN};
use crate::testutil::{TempDir, random_dataset, random_dataset_of};
use equirl_sim::TaskKind;

fn write_sample(dir: &TempDir, name: &str, task: TaskKind, h: usize) -> (PathBuf, Dataset) {
    let path = dir.path().join(name);
    let ds = random_dataset(11, task, h, 5);
    write_dataset(&path, &ds, false).unwrap();
    (path, ds)
}

fn err_text(path: &Path, expect: &Expect) -> String {
    let err = read_dataset(path, expect).expect_err("reading should fail");
    // The full chain, as the CLI prints it.
    let mut text = err.to_string();
    let mut source = std::error::Error::source(&err);
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

#[test]
fn round_trip_is_bit_exact() {
    let dir = TempDir::new("roundtrip");
    let (path, ds) = write_sample(&dir, "ds", TaskKind::BlockInBowl, 6);
    let back = read_dataset(&path, &Expect::default()).unwrap();
    assert_eq!(back, ds);
    for (a, b) in back.episodes().iter().zip(ds.episodes()) {
        let bits = |e: &Episode| {
            e.parts()
                .depth
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(a), bits(b));
    }
    // The data/ folder itself can be given too.
    assert_eq!(
        read_dataset(&path.join(DATA_DIR), &Expect::default()).unwrap(),
        ds
    );
    // Layout: dataset metadata, one folder per episode with its files.
    let data = path.join(DATA_DIR);
    assert!(data.join(METADATA_FILE).is_file());
    for i in 0..5 {
        assert!(data.join(i.to_string()).join(EPISODE_FILE).is_file());
        assert!(data.join(i.to_string()).join(METADATA_FILE).is_file());
    }
    // No staging directories left behind.
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("ds")]);
}

#[test]
fn metadata_has_minaris_keys() {
    let dir = TempDir::new("keys");
    let (path, ds) = write_sample(&dir, "ds", TaskKind::DrawerOpening, 3);
    let meta: serde_json::Value =
        serde_json::from_slice(&fs::read(path.join("data/metadata.json")).unwrap()).unwrap();
    assert_eq!(meta["data_format"], "arrow");
    assert_eq!(meta["jpeg_encoding"], false);
    assert_eq!(meta["total_episodes"], 5);
    assert_eq!(meta["total_steps"], ds.total_steps());
    assert_eq!(meta["minari_version"], MINARI_VERSION);
    assert_eq!(meta["dataset_id"], "equirl/drawer_opening-expert-v0");
    assert_eq!(meta["algorithm_name"], "expert");
    // Spaces are JSON strings, as minari stores them.
    let obs: serde_json::Value =
        serde_json::from_str(meta["observation_space"].as_str().unwrap()).unwrap();
    assert_eq!(obs["shape"], serde_json::json!([2, 3, 3]));
    assert_eq!(obs["high"][0][2][1], f64::from(DEPTH_MAX));
    assert_eq!(obs["high"][1][0][0], 1.0);
    assert_eq!(obs["low"][1][2][2], 0.0);
    let act: serde_json::Value =
        serde_json::from_str(meta["action_space"].as_str().unwrap()).unwrap();
    assert_eq!(
        act["low"],
        serde_json::json!([-1.0, -1.0, -1.0, -1.0, -1.0])
    );
    let ep: serde_json::Value =
        serde_json::from_slice(&fs::read(path.join("data/0/metadata.json")).unwrap()).unwrap();
    assert_eq!(ep["id"], 0);
    assert_eq!(ep["total_steps"], ds.episodes()[0].len());
    assert_eq!(ep["seed"], ds.episodes()[0].seed().unwrap());
    // Expert data carries no provenance key at all.
    assert!(meta["equirl"].get("provenance").is_none(), "{meta}");
}

#[test]
fn provenance_is_stored_under_equirl_and_read_back() {
    let dir = TempDir::new("provenance");
    let (meta, episodes) = random_dataset(12, TaskKind::BlockStacking, 4, 2).into_parts();
    let provenance =
        serde_json::json!({"threshold": 0.4, "reached_return": 0.4375, "env_steps": 3000});
    let ds = Dataset::new(
        DatasetMeta {
            provenance: provenance.clone(),
            ..meta
        },
        episodes,
    )
    .unwrap();
    let path = dir.path().join("ds");
    write_dataset(&path, &ds, false).unwrap();
    let file: serde_json::Value =
        serde_json::from_slice(&fs::read(path.join("data/metadata.json")).unwrap()).unwrap();
    assert_eq!(file["equirl"]["provenance"], provenance);
    let back = read_dataset(&path, &Expect::default()).unwrap();
    assert_eq!(back.meta().provenance, provenance);
    assert_eq!(back, ds);
}

/// The collection protocol is written under `equirl` and read back; a file
/// written before it was recorded (no key) reads as whole episodes, and an
/// unknown protocol is refused naming the file.
#[test]
fn collection_protocol_is_stored_under_equirl_and_read_back() {
    let dir = TempDir::new("collection");
    let (meta, episodes) = random_dataset(13, TaskKind::BlockInBowl, 4, 3).into_parts();
    let authors = Collection::Authors {
        envs: 5,
        until_finished: 1,
    };
    let ds = Dataset::new(
        DatasetMeta {
            collection: authors,
            ..meta.clone()
        },
        episodes.clone(),
    )
    .unwrap();
    let path = dir.path().join("authors");
    write_dataset(&path, &ds, false).unwrap();
    let meta_path = path.join("data/metadata.json");
    let mut file: serde_json::Value =
        serde_json::from_slice(&fs::read(&meta_path).unwrap()).unwrap();
    assert_eq!(
        file["equirl"]["collection"],
        serde_json::json!({"protocol": "authors", "envs": 5, "until_finished": 1})
    );
    let back = read_dataset(&path, &Expect::default()).unwrap();
    assert_eq!(back.meta().collection, authors);
    assert_eq!(back, ds);
    let summary = back.summary();
    assert_eq!(summary.collection, authors);
    let text = summary.to_string();
    assert!(
        text.contains("protocol        authors' (5 lock-step environments")
            && text.contains("when 1 episode had finished"),
        "{text}"
    );
    let json = serde_json::to_value(&summary).unwrap();
    assert_eq!(json["collection"]["protocol"], "authors");

    // Whole episodes are named too.
    let whole = Dataset::new(meta, episodes).unwrap();
    let wpath = dir.path().join("whole");
    write_dataset(&wpath, &whole, false).unwrap();
    let wfile: serde_json::Value =
        serde_json::from_slice(&fs::read(wpath.join("data/metadata.json")).unwrap()).unwrap();
    assert_eq!(
        wfile["equirl"]["collection"],
        serde_json::json!({"protocol": "whole_episodes"})
    );
    assert_eq!(
        read_dataset(&wpath, &Expect::default())
            .unwrap()
            .meta()
            .collection,
        Collection::WholeEpisodes
    );

    // An older file without the key: whole episodes.
    file["equirl"].as_object_mut().unwrap().remove("collection");
    fs::write(&meta_path, serde_json::to_vec_pretty(&file).unwrap()).unwrap();
    let old = read_dataset(&path, &Expect::default()).unwrap();
    assert_eq!(old.meta().collection, Collection::WholeEpisodes);
    assert_eq!(old.episodes(), ds.episodes());
    assert!(
        old.summary()
            .to_string()
            .contains("protocol        whole episodes")
    );

    // An unknown protocol is an error naming the file.
    file["equirl"]["collection"] = serde_json::json!({"protocol": "parallel", "envs": 5});
    fs::write(&meta_path, serde_json::to_vec_pretty(&file).unwrap()).unwrap();
    let e = format!("{:?}", read_dataset(&path, &Expect::default()).unwrap_err());
    assert!(e.contains("metadata.json") && e.contains("parallel"), "{e}");
}

#[test]
fn episode_file_has_padded_minari_columns() {
    let ds = random_dataset(3, TaskKind::BlockStacking, 2, 1);
    let ep = &ds.episodes()[0];
    let bytes = encode_episode(ep).unwrap();
    let reader = arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(bytes), None).unwrap();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    assert_eq!(batches.len(), 1);
    let b = &batches[0];
    assert_eq!(b.num_rows(), ep.len() + 1);
    let obs = column::<FixedSizeListArray>(b, "observations").unwrap();
    assert_eq!(obs.value_length(), 8);
    let first = obs.value(0);
    let first = first.as_any().downcast_ref::<Float32Array>().unwrap();
    assert_eq!(&first.values()[..4], ep.frame(0).depth);
    let flag = if ep.frame(0).holding { 1.0 } else { 0.0 };
    assert_eq!(&first.values()[4..], &[flag; 4]);
    let rewards = column::<Float64Array>(b, "rewards").unwrap();
    assert_eq!(rewards.value(ep.len()), 0.0, "pad row");
}

#[test]
fn refuses_to_overwrite_unless_forced() {
    let dir = TempDir::new("overwrite");
    let (path, _) = write_sample(&dir, "ds", TaskKind::BlockInBowl, 2);
    let other = random_dataset(99, TaskKind::BlockInBowl, 2, 2);
    let err = write_dataset(&path, &other, false).unwrap_err();
    assert!(matches!(err, DataError::AlreadyExists { .. }), "{err}");
    assert!(err.to_string().contains("--force"));
    write_dataset(&path, &other, true).unwrap();
    assert_eq!(read_dataset(&path, &Expect::default()).unwrap(), other);
    // --force never replaces something that is not a dataset.
    let precious = dir.path().join("precious");
    fs::create_dir(&precious).unwrap();
    fs::write(precious.join("notes.txt"), "keep me").unwrap();
    let err = write_dataset(&precious, &other, true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("is not a dataset directory"), "{err}");
    assert!(precious.join("notes.txt").is_file());
    let names: Vec<_> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "no staging or old copies left: {names:?}");
}

#[test]
fn expectations_are_checked() {
    let dir = TempDir::new("expect");
    let (path, _) = write_sample(&dir, "ds", TaskKind::BlockInBowl, 4);
    let wrong_task = Expect {
        task: Some(TaskKind::DrawerOpening),
        obs_size: None,
        ..Expect::default()
    };
    let err = err_text(&path, &wrong_task);
    assert!(
        err.contains("dataset holds task block_in_bowl, expected drawer_opening"),
        "{err}"
    );
    assert!(err.contains("data/metadata.json"), "{err}");
    let wrong_size = Expect {
        task: None,
        obs_size: Some(128),
        ..Expect::default()
    };
    assert!(err_text(&path, &wrong_size).contains("observations are 4×4 px, expected 128×128"));
    let right = Expect {
        task: Some(TaskKind::BlockInBowl),
        obs_size: Some(4),
        ..Expect::default()
    };
    read_dataset(&path, &right).unwrap();
}

/// Each corruption must give an error naming the file and the problem.
#[test]
fn corrupt_or_mismatched_files_give_clear_errors() {
    let dir = TempDir::new("corrupt");
    let fresh = |name: &str| write_sample(&dir, name, TaskKind::BlockInBowl, 4).0;
    // The structural checks behind the checksums (a dataset from another
    // writer has none); `checksums_catch_what_validation_cannot` covers those.
    let any = Expect {
        skip_checksums: true,
        ..Expect::default()
    };

    // Truncated Arrow file.
    let p = fresh("truncated");
    let f = p.join("data/2/part-0.arrow");
    let bytes = fs::read(&f).unwrap();
    fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/2/part-0.arrow") && err.contains("truncated"),
        "{err}"
    );

    // Missing dataset metadata.
    let p = fresh("nometa");
    fs::remove_file(p.join("data/metadata.json")).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("nometa") && err.contains("missing data/metadata.json"),
        "{err}"
    );

    // Missing episode metadata.
    let p = fresh("noepmeta");
    fs::remove_file(p.join("data/1/metadata.json")).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/1/metadata.json") && err.contains("cannot read"),
        "{err}"
    );

    // Missing episode folder / data file.
    let p = fresh("noep");
    fs::remove_dir_all(p.join("data/4")).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/4") && err.contains("episode folder 4 is missing"),
        "{err}"
    );
    let p = fresh("nofile");
    fs::remove_file(p.join("data/0/part-0.arrow")).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/0/part-0.arrow") && err.contains("missing"),
        "{err}"
    );

    // Broken JSON.
    let p = fresh("badjson");
    fs::write(p.join("data/metadata.json"), "{\"total_episodes\": 5,").unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/metadata.json: not a valid metadata file"),
        "{err}"
    );

    // Wrong shapes: an episode file of 3×3 observations in a 4×4 dataset.
    let p = fresh("shapes");
    let small = write_sample(&dir, "small", TaskKind::BlockInBowl, 3).0;
    fs::copy(
        small.join("data/0/part-0.arrow"),
        p.join("data/0/part-0.arrow"),
    )
    .unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/0/part-0.arrow") && err.contains("column \"observations\" is"),
        "{err}"
    );

    // Observation space that disagrees with obs_size.
    let p = fresh("space");
    let mpath = p.join("data/metadata.json");
    let text = fs::read_to_string(&mpath).unwrap();
    fs::write(&mpath, text.replace("\"obs_size\":4", "\"obs_size\":5")).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("observation_space: shape is [2,4,4], expected [2, 5, 5]"),
        "{err}"
    );

    // Another task's episode copied in.
    let p = fresh("mixed");
    let other = write_sample(&dir, "other", TaskKind::DrawerOpening, 4).0;
    fs::remove_dir_all(p.join("data/3")).unwrap();
    copy_dir(&other.join("data/3"), &p.join("data/3"));
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/3/metadata.json")
            && err.contains("episode of task drawer_opening in a dataset of task block_in_bowl"),
        "{err}"
    );

    // Step counts that disagree between metadata and data.
    let p = fresh("steps");
    let epath = p.join("data/0/metadata.json");
    let mut ep: serde_json::Value = serde_json::from_slice(&fs::read(&epath).unwrap()).unwrap();
    let t = ep["total_steps"].as_u64().unwrap();
    ep["total_steps"] = (t + 1).into();
    fs::write(&epath, serde_json::to_vec(&ep).unwrap()).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("data/0/part-0.arrow") && err.contains("rows, expected"),
        "{err}"
    );

    // An extra episode folder that the metadata does not list.
    let p = fresh("extra");
    copy_dir(&p.join("data/0"), &p.join("data/5"));
    let err = err_text(&p, &any);
    assert!(
        err.contains("episode folder 5 exists but metadata.json lists only 5"),
        "{err}"
    );

    // A second data file in an episode folder.
    let p = fresh("twofiles");
    fs::copy(p.join("data/1/part-0.arrow"), p.join("data/1/part-1.arrow")).unwrap();
    let err = err_text(&p, &any);
    assert!(err.contains("2 data files in one episode folder"), "{err}");

    // Stored returns that disagree with the episodes.
    let p = fresh("returns");
    let text = fs::read_to_string(mpath_of(&p)).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&text).unwrap();
    meta["equirl"]["mean_return"] = 0.5.into();
    fs::write(mpath_of(&p), serde_json::to_vec(&meta).unwrap()).unwrap();
    let err = err_text(&p, &any);
    assert!(
        err.contains("equirl.mean_return is 0.5, but the episodes give"),
        "{err}"
    );

    // Not a dataset at all.
    let err = err_text(&dir.path().join("nowhere"), &any);
    assert!(err.contains("nowhere: no such dataset directory"), "{err}");
}

/// What passes every structural check — an in-range byte flip in a depth
/// pixel, an episode's files copied over another's — is caught by the
/// checksums, naming the file; a cut file and a stray file are refused
/// before reading; a link to a device is never read, checksums or not;
/// `skip_checksums` reads a changed file; `verify_dataset` reports each file.
#[test]
fn checksums_catch_what_validation_cannot() {
    let dir = TempDir::new("sums");
    let (p, ds) = write_sample(&dir, "flip", TaskKind::BlockInBowl, 4);
    let unverified = Expect {
        skip_checksums: true,
        ..Expect::default()
    };
    // The last byte of the first observation's depth (little-endian f32 of a
    // value in [0, 0.32]): flipping its lowest bit keeps it in range.
    let f = p.join("data/2/part-0.arrow");
    let mut bytes = fs::read(&f).unwrap();
    let depth0 = ds.episodes()[2].parts().depth[0].to_le_bytes();
    let at = bytes
        .windows(4)
        .position(|w| w == depth0)
        .expect("the first depth value is stored verbatim");
    bytes[at] ^= 1;
    fs::write(&f, &bytes).unwrap();
    let err = err_text(&p, &Expect::default());
    assert!(
        err.contains("data/2/part-0.arrow") && err.contains("checksum mismatch"),
        "{err}"
    );
    let flipped = read_dataset(&p, &unverified).expect("in range: passes without checksums");
    assert_ne!(flipped, ds);
    let report = verify_dataset(&p).unwrap().unwrap();
    assert_eq!(report.len(), 2 * ds.episodes().len());
    let bad: Vec<_> = report.iter().filter(|(_, s)| !s.is_intact()).collect();
    assert_eq!(bad.len(), 1);
    assert_eq!(bad[0].0, "2/part-0.arrow");

    // Episode 1's files copied over episode 3's (ids fixed up to pass).
    let (p, _) = write_sample(&dir, "swap", TaskKind::BlockInBowl, 4);
    fs::copy(p.join("data/1/part-0.arrow"), p.join("data/3/part-0.arrow")).unwrap();
    let text = fs::read_to_string(p.join("data/1/metadata.json")).unwrap();
    fs::write(
        p.join("data/3/metadata.json"),
        text.replace("\"id\":1", "\"id\":3"),
    )
    .unwrap();
    let err = err_text(&p, &Expect::default());
    assert!(
        err.contains("data/3/") && err.contains("checksum mismatch"),
        "{err}"
    );

    // Cut short: refused on its length, before it is read.
    let (p, _) = write_sample(&dir, "cut", TaskKind::BlockInBowl, 4);
    let f = p.join("data/0/part-0.arrow");
    let bytes = fs::read(&f).unwrap();
    fs::write(&f, &bytes[..bytes.len() - 3]).unwrap();
    let err = err_text(&p, &Expect::default());
    assert!(
        err.contains("bytes, but") && err.contains("were written"),
        "{err}"
    );

    // A data file under another name than the one written.
    let (p, _) = write_sample(&dir, "renamed", TaskKind::BlockInBowl, 4);
    fs::rename(p.join("data/0/part-0.arrow"), p.join("data/0/part-9.arrow")).unwrap();
    let err = err_text(&p, &Expect::default());
    assert!(err.contains("not one of the files"), "{err}");

    // A link to a device that never ends: refused unread, with or without.
    #[cfg(unix)]
    {
        let (p, _) = write_sample(&dir, "zero", TaskKind::BlockInBowl, 4);
        let f = p.join("data/1/part-0.arrow");
        fs::remove_file(&f).unwrap();
        std::os::unix::fs::symlink("/dev/zero", &f).unwrap();
        for expect in [&Expect::default(), &unverified] {
            let err = err_text(&p, expect);
            assert!(
                err.contains("data/1/part-0.arrow") && err.contains("not a regular file"),
                "{err}"
            );
        }
    }
}

fn mpath_of(p: &Path) -> PathBuf {
    p.join("data/metadata.json")
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// Values that break the episode invariants are rejected on read, with the
/// file named, even when the Arrow file itself is well-formed.
#[test]
fn out_of_range_values_in_a_valid_file_are_rejected() {
    let dir = TempDir::new("range");
    let (path, ds) = write_sample(&dir, "ds", TaskKind::BlockInBowl, 2);
    let mut parts = ds.episodes()[1].parts().clone();
    let rows = parts.holding.len();
    // Bypass validation to write an out-of-range depth, as a foreign writer might.
    parts.depth[5] = 0.9;
    let bad = Episode::from_parts_unchecked(parts);
    fs::write(
        path.join("data/1/part-0.arrow"),
        encode_episode(&bad).unwrap(),
    )
    .unwrap();
    let unverified = Expect {
        skip_checksums: true,
        ..Expect::default()
    };
    let err = err_text(&path, &unverified);
    assert!(
        err.contains("data/1/part-0.arrow")
            && err.contains("observation 1 pixel (0, 1) has depth 0.9"),
        "{err} ({rows} rows)"
    );
}

/// Property test: arbitrary bytes, every truncation and random bit flips of
/// a real episode file go through the decoder without panicking. Flips that
/// leave a well-formed file with other in-range values may decode; every
/// other case must be an error.
#[test]
fn decoder_never_panics_on_arbitrary_bytes() {
    let ds = random_dataset(5, TaskKind::BlockInBowl, 3, 1);
    let ep = &ds.episodes()[0];
    let good = encode_episode(ep).unwrap();
    let steps = ep.len();
    assert!(decode_episode(&good, ObsView::TopDown, 3, steps).is_ok());
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut decoded = 0usize;
    let mut cases = 0usize;
    let mut multi_line = 0usize;
    // Every error is also one line as reported (the flatbuffer verifier's
    // traces span several).
    let mut check = |bytes: &[u8]| {
        cases += 1;
        match decode_episode(bytes, ObsView::TopDown, 3, steps) {
            Ok(_) => decoded += 1,
            Err(Decode::Arrow(e)) => {
                multi_line += usize::from(e.to_string().trim_end().contains('\n'));
                let shown = crate::error::ArrowMessage::from(e).to_string();
                assert!(!shown.contains('\n'), "{shown}");
            }
            Err(Decode::Invalid(problem)) => assert!(!problem.contains('\n'), "{problem}"),
            Err(Decode::ObsLength(_)) => {}
        }
    };
    // Random byte strings, some dressed with the Arrow magic to get past the first check.
    for _ in 0..2000 {
        let len = rng.random_range(0..600);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if len >= 18 && rng.random::<bool>() {
            bytes[..6].copy_from_slice(ARROW_MAGIC);
            let n = bytes.len();
            bytes[n - 6..].copy_from_slice(ARROW_MAGIC);
        }
        check(&bytes);
    }
    // Every truncation of the real file.
    for len in 0..good.len() {
        check(&good[..len]);
    }
    // Random single and multiple bit flips, and random byte overwrites.
    for i in 0..6000 {
        let mut bytes = good.clone();
        let flips = 1 + i % 4;
        for _ in 0..flips {
            let pos = rng.random_range(0..bytes.len());
            if i % 2 == 0 {
                bytes[pos] ^= 1 << rng.random_range(0..8);
            } else {
                bytes[pos] = rng.random();
            }
        }
        check(&bytes);
    }
    // Truncations never decode: the footer is gone.
    eprintln!("fuzz: {decoded} of {cases} decoded; {multi_line} multi-line Arrow errors folded");
    assert!(cases > 8000);
    assert!(
        decoded < cases / 2,
        "{decoded} of {cases} corrupt inputs decoded"
    );
}

/// The same corruptions through the whole reader (files on disk) also end
/// in errors, not panics.
#[test]
fn reader_never_panics_on_corrupt_files() {
    let dir = TempDir::new("fuzzdisk");
    let (path, _) = write_sample(&dir, "ds", TaskKind::BlockInBowl, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let targets = [
        "data/metadata.json",
        "data/0/metadata.json",
        "data/2/part-0.arrow",
    ];
    for target in targets {
        let file = path.join(target);
        let original = fs::read(&file).unwrap();
        for i in 0..150 {
            let mut bytes = original.clone();
            if i % 3 == 0 {
                bytes.truncate(rng.random_range(0..bytes.len()));
            } else {
                for _ in 0..1 + i % 5 {
                    let pos = rng.random_range(0..bytes.len());
                    bytes[pos] ^= 1 << rng.random_range(0..8);
                }
            }
            fs::write(&file, &bytes).unwrap();
            let _ = read_dataset(&path, &Expect::default());
        }
        fs::write(&file, &original).unwrap();
    }
    read_dataset(&path, &Expect::default()).unwrap();
}

/// A side-view dataset goes to disk and back bit for bit: its metadata says
/// the view and the `[5, H, H]` Box, its files hold lists of `5·H·H`.
#[test]
fn side_view_round_trip_is_bit_exact() {
    let dir = TempDir::new("side");
    let h = 24;
    let ds = random_dataset_of(21, ObsView::Side, TaskKind::BlockStacking, h, 2);
    let path = dir.path().join("side");
    write_dataset(&path, &ds, false).unwrap();
    let back = read_dataset(&path, &Expect::default()).unwrap();
    assert_eq!(back, ds);
    assert_eq!(back.meta().view, ObsView::Side);
    let bits = |e: &Episode| {
        let p = e.parts();
        (p.rgb.iter().chain(&p.depth))
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    for (a, b) in back.episodes().iter().zip(ds.episodes()) {
        assert_eq!(bits(a), bits(b));
    }

    let meta: serde_json::Value =
        serde_json::from_slice(&fs::read(mpath_of(&path)).unwrap()).unwrap();
    assert_eq!(meta["equirl"]["view"], "side");
    assert_eq!(meta["equirl"]["env_config"]["view"], "side");
    let obs: serde_json::Value =
        serde_json::from_str(meta["observation_space"].as_str().unwrap()).unwrap();
    assert_eq!(obs["shape"], serde_json::json!([5, h, h]));
    let bound = |key: &str, c: usize| obs[key][c][3][7].as_f64().unwrap() as f32;
    for c in 0..3 {
        assert_eq!(
            (bound("low", c), bound("high", c)),
            (0.0, 1.0),
            "colour {c}"
        );
    }
    assert_eq!(
        (bound("low", 3), bound("high", 3)),
        (SIDE_DEPTH_MIN, SIDE_DEPTH_MAX)
    );
    assert_eq!((bound("low", 4), bound("high", 4)), (0.0, 1.0));

    // The episode file: R, G, B, depth, holding, as the network input.
    let bytes = fs::read(path.join("data/0/part-0.arrow")).unwrap();
    let reader = arrow_ipc::reader::FileReader::try_new(std::io::Cursor::new(bytes), None).unwrap();
    let batch = reader.into_iter().next().unwrap().unwrap();
    let list = column::<FixedSizeListArray>(&batch, "observations").unwrap();
    assert_eq!(list.value_length() as usize, 5 * h * h);
    let values = list
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap();
    let ep = &ds.episodes()[0];
    let mut expected = Vec::new();
    for t in 0..=ep.len() {
        ep.frame(t).extend_channels(&mut expected);
    }
    assert_eq!(values.values(), expected.as_slice());
}

/// The top-down file of a side-view episode (depth in range, colour dropped).
fn as_top_down(ep: &Episode) -> Episode {
    let mut parts = ep.parts().clone();
    parts.view = ObsView::TopDown;
    parts.rgb.clear();
    parts.depth.fill(0.1);
    Episode::from_parts(parts).unwrap()
}

/// An episode file of the other view than the metadata's is refused, naming
/// the file, the list length found and what the metadata's view needs.
#[test]
fn an_episode_file_of_another_view_is_refused() {
    let dir = TempDir::new("view-mismatch");
    let h = 24;
    let any = Expect {
        skip_checksums: true,
        ..Expect::default()
    };
    // Metadata says side, the file holds 2-channel lists.
    let side = random_dataset_of(22, ObsView::Side, TaskKind::BlockInBowl, h, 2);
    let path = dir.path().join("side");
    write_dataset(&path, &side, false).unwrap();
    let top = as_top_down(&side.episodes()[1]);
    fs::write(
        path.join("data/1/part-0.arrow"),
        encode_episode(&top).unwrap(),
    )
    .unwrap();
    let err = read_dataset(&path, &any).unwrap_err();
    assert!(
        matches!(err, DataError::ViewMismatch { view: ObsView::Side, found, .. } if found == 2 * h * h),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(
        text.contains("data/1/part-0.arrow: observations are lists of 1152 values (2 channels of 24×24 px), but the dataset metadata says the side view: 5 channels (r, g, b, depth, holding), lists of 2880 values"),
        "{text}"
    );

    // Metadata says top-down, the file holds 5-channel lists.
    let (meta, episodes) = side.clone().into_parts();
    let tops: Vec<Episode> = episodes.iter().map(as_top_down).collect();
    let mut env_config = meta.env_config.clone();
    env_config.as_object_mut().unwrap().remove("view");
    let top_ds = Dataset::new(
        DatasetMeta {
            view: ObsView::TopDown,
            env_config,
            ..meta
        },
        tops,
    )
    .unwrap();
    let path = dir.path().join("top");
    write_dataset(&path, &top_ds, false).unwrap();
    fs::write(
        path.join("data/0/part-0.arrow"),
        encode_episode(&episodes[0]).unwrap(),
    )
    .unwrap();
    let text = err_text(&path, &any);
    assert!(
        text.contains("data/0/part-0.arrow: observations are lists of 2880 values (5 channels")
            && text.contains(
                "the dataset metadata says the top-down view: 2 channels (depth, holding)"
            ),
        "{text}"
    );

    // Metadata edited to say side over top-down files: its own Box disagrees.
    let fresh = dir.path().join("edited");
    write_dataset(&fresh, &top_ds, false).unwrap();
    let text = fs::read_to_string(mpath_of(&fresh)).unwrap();
    fs::write(
        mpath_of(&fresh),
        text.replace("\"obs_size\":24,", "\"obs_size\":24,\"view\":\"side\","),
    )
    .unwrap();
    let text = err_text(&fresh, &any);
    assert!(
        text.contains(
            "observation_space: shape is [2,24,24], expected [5, 24, 24] (equirl.view is side)"
        ),
        "{text}"
    );
}

/// The side view costs more bytes per transition: colour triples the image.
#[test]
fn a_side_view_transition_costs_two_and_a_half_top_down_ones() {
    let dir = TempDir::new("side-size");
    let h = 32;
    let side = random_dataset_of(23, ObsView::Side, TaskKind::DrawerOpening, h, 3);
    let (meta, episodes) = side.clone().into_parts();
    let mut env_config = meta.env_config.clone();
    env_config.as_object_mut().unwrap().remove("view");
    let top = Dataset::new(
        DatasetMeta {
            view: ObsView::TopDown,
            env_config,
            ..meta
        },
        episodes.iter().map(as_top_down).collect(),
    )
    .unwrap();
    let size = |ds: &Dataset, name: &str| {
        let path = dir.path().join(name);
        write_dataset(&path, ds, false).unwrap();
        (0..ds.episodes().len())
            .map(|i| {
                fs::metadata(path.join(format!("data/{i}/part-0.arrow")))
                    .unwrap()
                    .len()
            })
            .sum::<u64>() as f64
            / ds.total_steps() as f64
    };
    let ratio = size(&side, "side") / size(&top, "top");
    // Observations dominate: (5·H² + ε) / (2·H² + ε) with T + 1 rows per T steps.
    assert!(
        (2.3..2.5).contains(&ratio),
        "side/top-down bytes per transition {ratio}"
    );
}
