//! Tests of the TCP front against a plain echo server: relaying, hang, drop.

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use super::*;

async fn echo_server() -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    tokio::spawn(async move {
        loop {
            let (mut stream, _) = listener.accept().await.unwrap();
            tokio::spawn(async move {
                let mut buffer = [0u8; 1024];
                while let Ok(n) = stream.read(&mut buffer).await {
                    if n == 0 || stream.write_all(&buffer[..n]).await.is_err() {
                        return;
                    }
                }
            });
        }
    });
    address
}

async fn front() -> (Front, SocketAddr) {
    let (front, _restarts) = Front::new();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let _accept = front.accept(listener, echo_server().await);
    (front, address)
}

async fn round_trip(stream: &mut TcpStream, within: Duration) -> Option<Vec<u8>> {
    stream.write_all(b"ping").await.ok()?;
    let mut buffer = [0u8; 4];
    match tokio::time::timeout(within, stream.read_exact(&mut buffer)).await {
        Ok(Ok(_)) => Some(buffer.to_vec()),
        _ => None,
    }
}

#[tokio::test]
async fn a_hang_holds_every_byte_until_it_ends() {
    let (front, address) = front().await;
    let mut client = TcpStream::connect(address).await.unwrap();
    assert_eq!(
        round_trip(&mut client, Duration::from_secs(5)).await,
        Some(b"ping".to_vec())
    );
    front.hang(Duration::from_millis(600));
    assert!(front.is_hung());
    let started = tokio::time::Instant::now();
    assert_eq!(
        round_trip(&mut client, Duration::from_millis(200)).await,
        None,
        "no answer while hung"
    );
    // A new connection is accepted but not answered either.
    let mut late = TcpStream::connect(address).await.unwrap();
    let mut buffer = [0u8; 4];
    late.write_all(b"pong").await.unwrap();
    let answer = tokio::time::timeout(Duration::from_secs(5), late.read_exact(&mut buffer)).await;
    assert!(answer.is_ok(), "answered once the hang ended");
    assert_eq!(&buffer, b"pong");
    assert!(
        started.elapsed() >= Duration::from_millis(550),
        "{:?}",
        started.elapsed()
    );
    // The held request of the first client is delivered late, as by a stalled process.
    let mut held = [0u8; 4];
    client.read_exact(&mut held).await.unwrap();
    assert_eq!(&held, b"ping");
    assert!(!front.is_hung());
    front.hang(Duration::from_secs(60));
    front.end_hang();
    assert_eq!(
        round_trip(&mut client, Duration::from_secs(5)).await,
        Some(b"ping".to_vec())
    );
}

#[tokio::test]
async fn a_drop_closes_the_open_connections_only() {
    let (front, address) = front().await;
    let mut first = TcpStream::connect(address).await.unwrap();
    let mut second = TcpStream::connect(address).await.unwrap();
    for c in [&mut first, &mut second] {
        assert!(round_trip(c, Duration::from_secs(5)).await.is_some());
    }
    assert_eq!(front.connections(), 2);
    front.drop_connections();
    let mut buffer = [0u8; 4];
    let closed = tokio::time::timeout(Duration::from_secs(5), first.read(&mut buffer)).await;
    assert!(matches!(closed, Ok(Ok(0)) | Ok(Err(_))), "{closed:?}");
    let mut third = TcpStream::connect(address).await.unwrap();
    assert!(round_trip(&mut third, Duration::from_secs(5))
        .await
        .is_some());
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(front.connections(), 1, "the port stayed open");
}

#[tokio::test]
async fn a_deferred_fault_waits_for_the_next_request() {
    let (front, address) = front().await;
    let mut client = TcpStream::connect(address).await.unwrap();
    assert!(round_trip(&mut client, Duration::from_secs(5))
        .await
        .is_some());
    front.defer(ConnectionFault::Hang {
        duration: Duration::from_secs(60),
    });
    assert!(!front.is_hung(), "nothing yet");
    assert_eq!(
        round_trip(&mut client, Duration::from_millis(200)).await,
        None
    );
    assert!(front.is_hung(), "the request started it and is held");
}
