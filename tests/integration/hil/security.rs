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
    // Reported again on the next call, at once: not hidden behind silent retries.
    let started = std::time::Instant::now();
    let second = field.read().await.unwrap_err();
    assert_eq!(second, first);
    assert!(started.elapsed().as_secs_f64() < 0.5);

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
async fn a_write_to_a_read_only_tag_is_refused() {
    let server = support::start(support::server_config("november-15", 3, false, true)).await;
    let mut config = support::field_config(&server, Security::None, None);
    // A misconfigured setpoint node: the pH measurement, which is read-only (async-opcua
    // answers a Value write without CurrentWrite in the user access level so).
    config.nodes.co2_setpoint_l_min = config.nodes.ph.clone();
    let mut field = support::client(&config).await;
    let ph_before = field.read().await.unwrap().snapshot.ph;
    let e = field
        .write(FieldCommand {
            co2_setpoint_l_min: 3.0,
            heartbeat: 1,
            status: None,
        })
        .await
        .unwrap_err();
    assert_eq!(
        e,
        FieldError::WriteRefused {
            tag: "co2_setpoint_l_min",
            node_id: config.nodes.ph.clone(),
            status: "BadUserAccessDenied".to_string(),
        }
    );
    // The heartbeat in the same request was applied: the plant moved on one period, and the
    // pH it serves is the plant's, not the 3.0 that was refused.
    let after = field.read().await.unwrap().snapshot.ph;
    assert_eq!(
        (after.source_time - ph_before.source_time).num_seconds(),
        10
    );
    assert!(after.value > 6.0);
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
