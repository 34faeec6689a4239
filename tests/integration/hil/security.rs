//! Authentication, security and access refusals, seen through the daemon's client.

use phagent::field::{FieldCommand, FieldError, FieldIo, Security};

use super::support;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_credentials_and_anonymous_on_a_secure_only_server_are_refused() {
    // The None endpoint accepts only the operator; SignAndEncrypt only the operator.
    let server = support::start(support::server_config("november-15", 3, true, false)).await;
    let dir = tempfile::tempdir().unwrap();

    let wrong = support::credentials(dir.path(), support::USER, "not-the-password");
    let mut field = support::client(&support::field_config(
        &server,
        Security::None,
        Some(wrong.clone()),
    ))
    .await;
    let first = field.read().await.unwrap_err();
    assert!(
        matches!(first, FieldError::Authentication { .. }),
        "wrong password: {first}"
    );
    // Reported again on the next call, at once: not hidden behind silent retries (the bound
    // is loose for a loaded machine; a retry with backoff would take longer).
    let started = std::time::Instant::now();
    let second = field.read().await.unwrap_err();
    assert_eq!(second, first);
    assert!(started.elapsed().as_secs_f64() < 5.0);

    for security in [Security::None, Security::Basic256Sha256SignAndEncrypt] {
        let mut anonymous = support::client(&support::field_config(&server, security, None)).await;
        let e = anonymous.read().await.unwrap_err();
        assert!(
            matches!(e, FieldError::Authentication { .. }),
            "anonymous on {security:?}: {e}"
        );
        assert!(e.is_refusal());
    }

    let good = support::credentials(dir.path(), support::USER, support::PASSWORD);
    for security in [Security::None, Security::Basic256Sha256SignAndEncrypt] {
        let mut operator = support::client(&support::field_config(
            &server,
            security,
            Some(good.clone()),
        ))
        .await;
        let reading = operator
            .read()
            .await
            .unwrap_or_else(|e| panic!("{security:?}: {e}"));
        assert!(reading.snapshot.ph.value > 6.0 && reading.snapshot.ph.value < 11.0);
        operator
            .write(FieldCommand {
                co2_setpoint_l_min: 2.0,
                heartbeat: 1,
                status: None,
            })
            .await
            .unwrap_or_else(|e| panic!("{security:?}: {e}"));
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_read_only_setpoint_tag_is_refused_at_connect_and_nothing_is_written() {
    let server = support::start(support::server_config("november-15", 3, false, true)).await;
    let mut config = support::field_config(&server, Security::None, None);
    // A misconfigured setpoint node: the pH measurement, which is read-only.
    config.nodes.co2_setpoint_l_min = config.nodes.ph.clone();
    let mut field = support::client(&config).await;
    let elapsed_before = server.with_plant(|p| p.elapsed_s());
    let expected = FieldError::TagsRefused {
        endpoint: server.endpoint_url(),
        problems: vec![format!(
            "field.nodes.co2_setpoint_l_min ({}): the server allows it read-only: this tag is written",
            config.nodes.ph.id
        )],
    };
    assert_eq!(field.read().await.unwrap_err(), expected);
    // A refusal: the next calls say the same at once, and nothing reached the plant.
    let e = field
        .write(FieldCommand {
            co2_setpoint_l_min: 3.0,
            heartbeat: 1,
            status: None,
        })
        .await
        .unwrap_err();
    assert_eq!(e, expected);
    assert_eq!(server.with_plant(|p| p.elapsed_s()), elapsed_before);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_untrusted_server_certificate_is_reported_as_a_certificate_refusal() {
    let server = support::start(support::server_config("november-15", 3, true, false)).await;
    let dir = tempfile::tempdir().unwrap();
    let good = support::credentials(dir.path(), support::USER, support::PASSWORD);
    let mut config =
        support::field_config(&server, Security::Basic256Sha256SignAndEncrypt, Some(good));
    // A client PKI that has never seen this server and does not trust it on first contact.
    config.pki_dir = dir.path().join("client-pki");
    config.trust_server_certs = false;
    let mut field = support::client(&config).await;
    let e = field.read().await.unwrap_err();
    assert!(
        matches!(e, FieldError::Certificate { ref status, .. } if status.starts_with("BadCertificate")),
        "{e}"
    );
    assert_eq!(
        field.read().await.unwrap_err(),
        e,
        "reported again, not retried silently"
    );
    server.shutdown().await.unwrap();
}

/// `phagent run` (a process) with SignAndEncrypt, `trust_server_certs = false` and an empty
/// trusted store: it never takes the valve (the PLC keeps its local PI) and the audit log names
/// the certificate refusal. With the refused certificate moved from the PKI's `rejected/` into
/// its `trusted/` (what operations.md tells the operator to do) the next start connects.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_refuses_an_untrusted_server_certificate_until_it_is_trusted() {
    let server = support::start(support::server_config("november-15", 3, true, false)).await;
    let dir = tempfile::tempdir().unwrap();
    let credentials = support::credentials(dir.path(), support::USER, support::PASSWORD);
    let pki = dir.path().join("client-pki");
    let run = |name: &'static str| {
        let instance = dir.path().join(name);
        std::fs::create_dir_all(&instance).unwrap();
        let text =
            support::daemon_config(&instance, &server.endpoint_url(), server.namespace_index())
                .replace(
                    "security = \"none\"",
                    &format!(
                        "security = \"basic256-sha256-sign-and-encrypt\"\ncredentials_file = {:?}",
                        credentials.display().to_string()
                    ),
                )
                .replace(
                    &format!(
                        "{:?}",
                        support::pki_root().join("client").display().to_string()
                    ),
                    &format!("{:?}", pki.display().to_string()),
                )
                .replace("trust_server_certs = true", "trust_server_certs = false")
                .replace("[nightly]\n", "[nightly]\nenabled = false\n");
        assert!(text.contains("trust_server_certs = false") && text.contains("client-pki"));
        let config = instance.join("phagent.toml");
        std::fs::write(&config, text).unwrap();
        let mut command = tokio::process::Command::new(support::phagent());
        command
            .args(["run", "--max-ticks", "5", "--config"])
            .arg(&config)
            .env("OMP_NUM_THREADS", "1");
        (instance, command)
    };
    let plc_local = || server.with_plant(|p| p.simulation().plc_local_control_active());
    assert!(plc_local(), "the PLC's local PI acts before any daemon");

    let (refused, mut command) = run("refused");
    let out = command.output().await.unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = support::audit_events(&refused.join("log"));
    assert!(
        support::of_kind(&events, "first_good_read").is_empty(),
        "connected to an untrusted server:\n{stderr}"
    );
    let lost = support::of_kind(&events, "connection_lost");
    assert_eq!(lost.len(), 1, "{stderr}");
    let error = lost[0]["error"].as_str().unwrap();
    assert!(
        error.contains("certificate or security refused: BadCertificate"),
        "{error}"
    );
    assert!(plc_local(), "the PLC keeps its local PI");
    let historian =
        phagent::historian::Historian::open_read_only(&refused.join("state/historian.sqlite"))
            .unwrap();
    let rows = historian
        .ticks(
            chrono::DateTime::<chrono::Utc>::MIN_UTC,
            chrono::DateTime::<chrono::Utc>::MAX_UTC,
        )
        .unwrap();
    assert_eq!(rows.len(), 5);
    assert!(
        rows.iter().all(|r| r.read_error.is_some()),
        "no tick read the plant"
    );

    // The operator's step: the refused certificate, kept in rejected/, moved into trusted/.
    let rejected: Vec<_> = std::fs::read_dir(pki.join("rejected"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(rejected.len(), 1, "{rejected:?}");
    std::fs::create_dir_all(pki.join("trusted")).unwrap();
    let trusted = pki.join("trusted").join(rejected[0].file_name().unwrap());
    std::fs::rename(&rejected[0], &trusted).unwrap();

    let (accepted, mut command) = run("accepted");
    let out = command.output().await.unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = support::audit_events(&accepted.join("log"));
    assert_eq!(
        support::of_kind(&events, "first_good_read").len(),
        1,
        "{stderr}"
    );
    assert!(
        support::of_kind(&events, "connection_lost").is_empty(),
        "{stderr}"
    );
    assert!(
        !plc_local(),
        "the daemon's heartbeat took the valve from the PLC"
    );
    server.shutdown().await.unwrap();
}
