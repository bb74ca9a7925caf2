use super::*;

/// A fake model `dir/<stem>.onnx` with its three parts and a card: the store copies bytes,
/// and checks names and hashes, never the networks.
fn fake_model(dir: &Path, stem: &str) -> PathBuf {
    let model = dir.join(format!("{stem}.onnx"));
    std::fs::write(&model, b"whole").unwrap();
    for part in REQUIRED_PARTS {
        std::fs::write(part_path(&model, part), part.as_bytes()).unwrap();
    }
    std::fs::write(dir.join(format!("{stem}.eval.md")), "# card\nMAE 0.05\n").unwrap();
    model
}

fn lineage() -> Lineage {
    Lineage {
        source: "test".into(),
        stored_utc: "2026-12-20T00:00:00Z".into(),
        ..Lineage::default()
    }
}

#[test]
fn a_model_goes_in_whole_is_listed_current_verified_and_exported() {
    let src = tempfile::tempdir().unwrap();
    let root = tempfile::tempdir().unwrap();
    let store = Store::at(root.path().join("models"));
    assert!(
        store.list().unwrap().is_empty(),
        "a missing root is an empty store"
    );
    let model = fake_model(src.path(), "lite");
    let stored = store.import(&model, "field-1", &lineage()).unwrap();
    assert_eq!(stored, store.root().join("field-1/field-1.onnx"));
    assert_eq!(
        std::fs::read(part_path(&stored, "fusion")).unwrap(),
        b"fusion"
    );
    let list = store.list().unwrap();
    assert_eq!(list.len(), 1);
    assert!(list[0].current && list[0].has_card, "{list:?}");
    assert_eq!(store.current().as_deref(), Some("field-1"));
    store.verify("field-1").unwrap();
    assert!(store.card("field-1").unwrap().unwrap().contains("MAE 0.05"));
    // Exported, it imports again elsewhere under another name, card and all.
    let out = tempfile::tempdir().unwrap();
    let exported = store.export("field-1", out.path()).unwrap();
    let second = store.import(&exported, "field-2", &lineage()).unwrap();
    assert!(second.is_file());
    assert_eq!(
        store.card("field-2").unwrap(),
        store.card("field-1").unwrap()
    );
    // The first import made itself current; the second did not take over.
    assert_eq!(store.current().as_deref(), Some("field-1"));
    store.set_current("field-2").unwrap();
    assert_eq!(store.current().as_deref(), Some("field-2"));
}

#[test]
fn bad_input_is_refused_with_the_store_unchanged() {
    let src = tempfile::tempdir().unwrap();
    let root = tempfile::tempdir().unwrap();
    let store = Store::at(root.path());
    let model = fake_model(src.path(), "lite");
    for bad in ["", ".hidden", "a/b", "../up", &"x".repeat(65)] {
        assert!(
            matches!(
                store.import(&model, bad, &lineage()),
                Err(StoreError::BadName(_))
            ),
            "{bad:?}"
        );
    }
    std::fs::remove_file(part_path(&model, "compress")).unwrap();
    let e = store.import(&model, "broken", &lineage()).unwrap_err();
    assert!(e.to_string().contains("lite.compress.onnx"), "{e}");
    assert!(!root.path().join("broken").exists());
    assert!(store.list().unwrap().is_empty());
    let e = store
        .import(&src.path().join("none.onnx"), "none", &lineage())
        .unwrap_err();
    assert!(matches!(e, StoreError::NotAModel(..)), "{e}");
    let e = store.set_current("none").unwrap_err();
    assert!(matches!(e, StoreError::NoModel(..)), "{e}");
    let good = fake_model(src.path(), "good");
    store.import(&good, "good", &lineage()).unwrap();
    let e = store.import(&good, "good", &lineage()).unwrap_err();
    assert!(matches!(e, StoreError::Exists(_)), "{e}");
}

#[test]
fn a_damaged_model_fails_verification_and_a_crash_leaves_no_half_model() {
    let src = tempfile::tempdir().unwrap();
    let root = tempfile::tempdir().unwrap();
    let store = Store::at(root.path());
    let model = fake_model(src.path(), "lite");
    store.import(&model, "m", &lineage()).unwrap();
    std::fs::write(root.path().join("m/m.image.onnx"), b"changed").unwrap();
    let e = store.verify("m").unwrap_err();
    assert!(e.to_string().contains("m.image.onnx"), "{e}");
    assert!(store.export("m", &src.path().join("out")).is_err());
    // An import cut short leaves only a hidden folder: never listed, removed by the next one.
    let leftover = root.path().join(".incoming-n-1");
    std::fs::create_dir(&leftover).unwrap();
    std::fs::write(leftover.join("n.onnx"), b"half").unwrap();
    assert_eq!(store.list().unwrap().len(), 1);
    store.import(&model, "n", &lineage()).unwrap();
    assert!(!leftover.exists());
}

#[test]
fn the_shipped_model_is_installed_once() {
    let src = tempfile::tempdir().unwrap();
    let root = tempfile::tempdir().unwrap();
    let store = Store::at(root.path());
    let model = fake_model(src.path(), "lite");
    assert!(store.install_shipped(&model).unwrap().is_some());
    assert!(store.install_shipped(&model).unwrap().is_none());
    let list = store.list().unwrap();
    assert_eq!(list.len(), 1);
    assert_eq!(list[0].name, "lite");
    assert!(list[0].lineage.recipe.contains_key("shipped"));
    assert_eq!(store.current().as_deref(), Some("lite"));
}
