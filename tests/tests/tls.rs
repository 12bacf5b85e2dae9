//! TLS on the service port (`serve --tls-cert --tls-key [--client-ca]`): over
//! `https://` with `--ca-file` every frame is acknowledged; a plaintext client gets
//! nothing through; with a client CA, an edge without a certificate is refused and
//! one with a certificate streams; a robot's token is still bound to its robot.
//! The test PKI (a CA, a server certificate for 127.0.0.1, a client certificate) is
//! made with the `openssl` command line (`scripts/setup` installs it).

#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{acked, fixture, stream_with, token_file, Cloud};
use semlink_proto::manifest::sha256_hex;

struct Pki {
    ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
}

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("openssl (scripts/setup installs it)");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// An EC P-256 CA and two leaves it signs, valid for two days.
fn make_pki(dir: &Path) -> Pki {
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let ca = [
        &["req", "-x509"][..],
        &ec,
        &["-keyout", "ca.key", "-out", "ca.pem", "-days", "2"],
        &["-subj", "/CN=semlink-test-ca"],
        &["-addext", "basicConstraints=critical,CA:TRUE"],
        &["-addext", "keyUsage=critical,keyCertSign,cRLSign"],
    ]
    .concat();
    openssl(dir, &ca);
    for (who, ext) in [
        (
            "server",
            "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\n",
        ),
        ("client", "extendedKeyUsage=clientAuth\n"),
    ] {
        let (key, csr, pem) = (
            format!("{who}.key"),
            format!("{who}.csr"),
            format!("{who}.pem"),
        );
        let subj = format!("/CN=semlink-{who}");
        let req = [
            &["req"][..],
            &ec,
            &["-keyout", &key, "-out", &csr, "-subj", &subj],
        ]
        .concat();
        openssl(dir, &req);
        let extfile = format!("{who}.ext");
        std::fs::write(
            dir.join(&extfile),
            format!("basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n{ext}"),
        )
        .unwrap();
        openssl(
            dir,
            &[
                "x509",
                "-req",
                "-in",
                &csr,
                "-CA",
                "ca.pem",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-out",
                &pem,
                "-days",
                "2",
                "-extfile",
                &extfile,
            ],
        );
    }
    let p = |f: &str| dir.join(f);
    Pki {
        ca: p("ca.pem"),
        server: (p("server.pem"), p("server.key")),
        client: (p("client.pem"), p("client.key")),
    }
}

fn tls_cloud(work: &Path, pki: &Pki, extra: &[&str]) -> Cloud {
    let mut args = vec![
        "--tls-cert",
        pki.server.0.to_str().unwrap(),
        "--tls-key",
        pki.server.1.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Cloud::start_tls(work, &args)
}

fn stream(cloud: &Cloud, token: &Path, run: u64, extra: &[&str]) -> Output {
    let mut args = vec!["--max-retries", "1"];
    args.extend_from_slice(extra);
    stream_with(cloud, &fixture(), token, run, &args)
}

#[test]
fn over_tls_every_frame_is_acked_and_plaintext_gets_nothing_through() {
    let work = tempfile::tempdir().unwrap();
    let pki = make_pki(work.path());
    let cloud = tls_cloud(work.path(), &pki, &[]);
    let token = token_file(work.path());
    let ca = pki.ca.to_str().unwrap();

    assert_eq!(acked(&stream(&cloud, &token, 1, &["--ca-file", ca])), 5);
    let dump = semlink_rgbd::tum::TumDump::open(cloud.out.join("robot/run-1")).unwrap();
    assert_eq!(dump.len(), 5, "all frames stored");

    // Without the private CA the server's certificate is not trusted.
    let out = stream(&cloud, &token, 2, &[]);
    assert!(!out.status.success(), "an unknown CA must not be trusted");

    // A plaintext gRPC client, and plaintext HTTP: nothing gets through.
    let plain = Cloud::url(&cloud).replace("https://", "http://");
    let out = common::edge(&[
        "stream",
        "--dump",
        fixture().to_str().unwrap(),
        "--cloud",
        &plain,
        "--token-file",
        token.to_str().unwrap(),
        "--run-id",
        "3",
        "--max-retries",
        "1",
        "--json",
    ]);
    assert!(!out.status.success(), "plaintext gRPC was served");
    assert!(
        cloud.http_get("/healthz").is_none(),
        "plaintext HTTP was served"
    );
    assert!(!cloud.out.join("robot/run-2").exists() && !cloud.out.join("robot/run-3").exists());
}

#[test]
fn with_a_client_ca_only_edges_with_a_certificate_stream() {
    let work = tempfile::tempdir().unwrap();
    let pki = make_pki(work.path());
    let tok = work.path().join("tok-r1");
    std::fs::write(&tok, "robot-one-secret\n").unwrap();
    let robots = work.path().join("robot-tokens");
    let line = format!("r1 {}\n", sha256_hex(b"robot-one-secret"));
    std::fs::write(&robots, line).unwrap();
    let cloud = tls_cloud(
        work.path(),
        &pki,
        &[
            "--client-ca",
            pki.ca.to_str().unwrap(),
            "--robot-tokens",
            robots.to_str().unwrap(),
        ],
    );
    let ca = pki.ca.to_str().unwrap();
    let (cert, key) = (
        pki.client.0.to_str().unwrap(),
        pki.client.1.to_str().unwrap(),
    );
    let with_cert = ["--ca-file", ca, "--client-cert", cert, "--client-key", key];

    let out = stream(
        &cloud,
        &tok,
        1,
        &[&with_cert[..], &["--robot-id", "r1"]].concat(),
    );
    assert_eq!(acked(&out), 5);

    let out = stream(&cloud, &tok, 2, &["--ca-file", ca, "--robot-id", "r1"]);
    assert!(
        !out.status.success(),
        "an edge without a client certificate streamed"
    );
    assert!(!cloud.out.join("r1/run-2").exists());

    // Over mutual TLS a robot's token still opens only its own robot.
    let out = stream(
        &cloud,
        &tok,
        3,
        &[&with_cert[..], &["--robot-id", "r2"]].concat(),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("PermissionDenied"),
        "{stderr}"
    );
    assert!(!cloud.out.join("r2").exists());
}
