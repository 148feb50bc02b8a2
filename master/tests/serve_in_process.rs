//! `modbots serve`'s service runs in-process and stops when its shutdown future completes: an
//! experiment waiting for workers is paused, not cancelled, so the next service resumes it. No
//! signal is involved (the binary owns those).

use modbots_master::scheduler::WorkerPool;
use modbots_master::service::{ServeOptions, run};
use modbots_master::stop::Stop;
use modbots_master::store::{EXPERIMENT_TABLE_FILE, ExperimentState, ExperimentTable};
use modbots_proto::pb;
use modbots_proto::pb::experiments_client::ExperimentsClient;
use std::time::Duration;

#[test]
fn the_service_stops_when_its_shutdown_completes_and_keeps_its_experiments() {
    let data =
        std::env::temp_dir().join(format!("modbots-serve-in-process-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&data);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let id = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        // No worker: the experiment waits for one to join.
        let pool = WorkerPool::open(Duration::from_secs(30));
        let stop = Stop::new();
        let shutdown = {
            let stop = stop.clone();
            async move { stop.stopped().await }
        };
        let options = ServeOptions {
            data: data.clone(),
            token: None,
            protect_health: false,
            max_running: None,
            http: None,
        };
        let server = tokio::spawn(run(listener, options, pool, shutdown));
        let mut client = ExperimentsClient::connect(format!("http://{address}"))
            .await
            .unwrap();
        let submitted = client
            .submit(pb::SubmitRequest {
                request_id: "in-process".into(),
                config_toml: "controller = \"sine\"\npopulation = 4\ngenerations = 2\n".into(),
                name: String::new(),
                weight: 1,
            })
            .await
            .unwrap()
            .into_inner();
        // It starts, and waits for a worker.
        let mut state = pb::ExperimentState::Queued as i32;
        for _ in 0..100 {
            let s = client
                .get(pb::GetRequest {
                    id: submitted.id.clone(),
                })
                .await
                .unwrap()
                .into_inner();
            state = s.state;
            if state == pb::ExperimentState::Running as i32 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert_eq!(state, pb::ExperimentState::Running as i32);
        drop(client);
        stop.request();
        tokio::time::timeout(Duration::from_secs(20), server)
            .await
            .expect("the service stops within 20 s of its shutdown")
            .unwrap()
            .unwrap();
        submitted.id
    });
    // Paused for the next service, not cancelled or failed.
    let table = ExperimentTable::open(&data.join(EXPERIMENT_TABLE_FILE)).unwrap();
    let rows = table.all().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(
        (rows[0].id.as_str(), rows[0].state),
        (id.as_str(), ExperimentState::Running)
    );
    std::fs::remove_dir_all(data).unwrap();
}
