//! The worker's server runs in-process and stops when its shutdown future completes: no signal
//! is involved (the binary owns those).

use modbots_common::ModelVersion;
use modbots_proto::pb;
use modbots_proto::pb::evaluator_client::EvaluatorClient;
use modbots_worker::service::{Access, serve};
use std::time::Duration;

#[test]
fn a_worker_server_stops_when_its_shutdown_completes() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(listener, 1, Access::default(), async {
            let _ = stopped.await;
        }));
        let mut client = EvaluatorClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
        assert_eq!(info.threads, 1);
        assert_eq!(info.engine_fingerprint, ModelVersion::CURRENT.identity());
        drop(client);
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(10), server)
            .await
            .expect("the server stops within 10 s of its shutdown")
            .unwrap()
            .unwrap();
        assert!(
            tokio::net::TcpStream::connect(address).await.is_err(),
            "the server still accepts connections"
        );
    });
}
