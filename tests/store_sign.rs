//! ed25519 signatures: keygen and sign (library and CLI), and install refusing unsigned
//! and wrongly signed bundles once `store.trusted_keys` is set.

mod common;
mod store_util;

use armpilot::store::{Source, Store, sign};
use std::fs;
use std::path::Path;
use store_util::*;

fn signed_store(tmp: &Path, keys: Vec<String>) -> (Store, armpilot::store::InstallOptions) {
    let root = tmp.join("store");
    let mut o = opts(&root);
    o.board.store.trusted_keys = keys;
    (Store::open(&root).unwrap(), o)
}

fn install(store: &Store, o: &armpilot::store::InstallOptions, b: &Path) -> Result<String, String> {
    store
        .install(Source::Dir(b.to_path_buf()), o)
        .map(|r| r.signed_by.unwrap_or_default())
        .map_err(|e| e.to_string())
}

#[test]
fn signed_bundle_installs_and_unsigned_or_badly_signed_do_not() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("release.key");
    let public = sign::keygen(&key).unwrap();
    assert_eq!(
        fs::read_to_string(tmp.path().join("release.key.pub"))
            .unwrap()
            .trim(),
        public
    );
    use std::os::unix::fs::PermissionsExt;
    assert_eq!(
        fs::metadata(&key).unwrap().permissions().mode() & 0o777,
        0o600
    );
    assert!(sign::keygen(&key).is_err(), "keygen never overwrites a key");
    let other = tmp.path().join("other.key");
    sign::keygen(&other).unwrap();

    let (store, o) = signed_store(
        tmp.path(),
        vec!["00".repeat(32).replace("00", "11"), public.clone()],
    );

    let good = variant(tmp.path(), "good", "0.2.0");
    assert_eq!(sign::sign_bundle(&key, &good).unwrap(), public);
    assert_eq!(
        fs::read_to_string(good.join("manifest.sig"))
            .unwrap()
            .trim()
            .len(),
        128
    );
    assert_eq!(
        install(&store, &o, &good).unwrap(),
        public,
        "verified by the second trusted key"
    );
    let current = store.link_name("current").unwrap();
    assert!(
        store.current().unwrap().join("manifest.sig").exists(),
        "the signature is kept with the version"
    );

    let unsigned = variant(tmp.path(), "unsigned", "0.3.0");
    let e = install(&store, &o, &unsigned).unwrap_err();
    assert!(
        e.contains("manifest.sig") && e.contains("unsigned") && e.contains("trusted_keys"),
        "{e}"
    );

    let wrong_key = variant(tmp.path(), "wrong", "0.3.0");
    sign::sign_bundle(&other, &wrong_key).unwrap();
    let e = install(&store, &o, &wrong_key).unwrap_err();
    assert!(
        e.contains("manifest.sig") && e.contains("does not verify"),
        "{e}"
    );

    // Signed, then the manifest edited: the signature no longer covers it.
    let edited = variant(tmp.path(), "edited", "0.3.0");
    sign::sign_bundle(&key, &edited).unwrap();
    edit_manifest(&edited, |t| t.replace("seeded untrained", "trained"));
    let e = install(&store, &o, &edited).unwrap_err();
    assert!(e.contains("does not verify"), "{e}");

    let garbage = variant(tmp.path(), "garbage", "0.3.0");
    fs::write(garbage.join("manifest.sig"), "abc").unwrap();
    let e = install(&store, &o, &garbage).unwrap_err();
    assert!(e.contains("64 raw bytes or 128 hex digits"), "{e}");

    assert_eq!(
        store.link_name("current").unwrap(),
        current,
        "refusals leave current alone"
    );
    assert_complete(&store.current().unwrap());
}

#[test]
fn raw_signature_bytes_are_accepted_and_tar_keeps_the_signature() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("k");
    let public = sign::keygen(&key).unwrap();
    let b = variant(tmp.path(), "b", "0.2.0");
    sign::sign_bundle(&key, &b).unwrap();
    let hex_sig = fs::read_to_string(b.join("manifest.sig")).unwrap();
    fs::write(b.join("manifest.sig"), hex::decode(hex_sig.trim()).unwrap()).unwrap();
    let (store, o) = signed_store(tmp.path(), vec![public]);
    let mut t = tar::Builder::new(Vec::new());
    t.append_dir_all(".", &b).unwrap();
    let r = install_tar(&store, t.into_inner().unwrap(), &o).unwrap();
    assert!(r.signed_by.is_some());
}

#[test]
fn without_trusted_keys_signatures_are_not_required() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, o) = signed_store(tmp.path(), vec![]);
    let b = variant(tmp.path(), "b", "0.2.0");
    fs::write(b.join("manifest.sig"), "not checked").unwrap();
    assert_eq!(install(&store, &o, &b).unwrap(), "");
}

#[test]
fn cli_keygen_and_sign() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("release.key");
    let out = common::armpilot()
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let public = fs::read_to_string(tmp.path().join("release.key.pub"))
        .unwrap()
        .trim()
        .to_string();
    assert!(
        text.contains(&format!("trusted_keys = [\"{public}\"]")),
        "{text}"
    );

    let b = variant(tmp.path(), "b", "0.2.0");
    let out = common::armpilot()
        .args(["sign", "--key"])
        .arg(&key)
        .arg(&b)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stdout).contains(&public));

    // Signing refuses a bundle whose files do not match its manifest.
    fs::write(b.join("golden.bin"), b"oops").unwrap();
    let out = common::armpilot()
        .args(["sign", "--key"])
        .arg(&key)
        .arg(&b)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("golden.bin"),
        "{out:?}"
    );
}

#[test]
fn rollback_to_an_unsigned_version_is_refused_once_keys_are_trusted() {
    // Installed while the board trusted no keys; then keys are configured.
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("release.key");
    sign::keygen(&key).unwrap();
    let (store, plain) = signed_store(tmp.path(), vec![]);
    install(&store, &plain, &copy_bundle(tmp.path(), "old")).unwrap();
    let unsigned = store.link_name("current").unwrap();
    let public = fs::read_to_string(tmp.path().join("release.key.pub")).unwrap();
    let mut keyed = plain;
    keyed.board.store.trusted_keys = vec![public.trim().to_string()];
    let good = variant(tmp.path(), "good", "0.2.0");
    sign::sign_bundle(&key, &good).unwrap();
    install(&store, &keyed, &good).unwrap();
    let signed = store.link_name("current").unwrap();

    let e = store.rollback(None, &keyed).unwrap_err().to_string();
    assert!(
        e.contains(&unsigned) && e.contains("manifest.sig"),
        "the refusal names the version and the signature: {e}"
    );
    assert_eq!(
        store.link_name("current").unwrap(),
        signed,
        "nothing changed"
    );
    let e = store
        .rollback(Some(&unsigned), &keyed)
        .unwrap_err()
        .to_string();
    assert!(e.contains("manifest.sig"), "{e}");
    assert_eq!(store.link_name("current").unwrap(), signed);
}
