//! The dashboard's static shell against a real server (random loopback port, temporary SQLite
//! file): every embedded file answers with its content type and validators, a matching
//! `If-None-Match` gives 304, unknown names are 404 `not_found`, and the page refers only to files
//! the server has (nothing from another host). The page itself runs in tests/browser.

use hycbf::jobs::JobConfig;
use hycbf::service::dashboard;
use hycbf_testkit::server::{Server, TestSynth};

/// The shared in-process server with the service's default job settings but one worker.
async fn start() -> Server {
    Server::start(&TestSynth::default(), |c| c.jobs = JobConfig { workers: 1, ..JobConfig::default() }).await
}

fn expected_type(name: &str) -> &'static str {
    match name.rsplit('.').next().unwrap() {
        "html" => "text/html; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "js" => "text/javascript; charset=utf-8",
        "svg" => "image/svg+xml",
        "json" => "application/json",
        other => panic!("an asset of unexpected type .{other}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_asset_is_served_with_its_type_and_a_validator() {
    let mut srv = start().await;
    let client = reqwest::Client::new();

    let index = client.get(format!("{}/", srv.base)).send().await.unwrap();
    assert_eq!(index.status(), 200);
    assert_eq!(index.headers()["content-type"], "text/html; charset=utf-8");
    assert_eq!(index.headers()["cache-control"], "no-cache");
    assert!(index.headers()["content-security-policy"].to_str().unwrap().contains("default-src 'self'"));
    let html = index.text().await.unwrap();
    assert!(html.contains(r#"<script type="module" src="/ui/app.js">"#));

    let names: Vec<&str> = dashboard::asset_names().collect();
    for name in &names {
        let r = client.get(format!("{}/ui/{name}", srv.base)).send().await.unwrap();
        assert_eq!(r.status(), 200, "/ui/{name}");
        assert_eq!(r.headers()["content-type"], expected_type(name), "/ui/{name}");
        assert_eq!(r.headers()["x-content-type-options"], "nosniff");
        let etag = r.headers()["etag"].to_str().unwrap().to_string();
        let body = r.text().await.unwrap();
        assert!(!body.is_empty(), "/ui/{name} is empty");
        // Nothing is loaded from elsewhere: no absolute URLs in the page, its scripts or styles.
        if !name.ends_with(".json") && !name.ends_with(".svg") {
            assert!(!body.contains("http://") && !body.contains("https://"), "/ui/{name} refers to another host");
        }
        // Every module it imports is one the server has.
        for import in body.split("from './").skip(1) {
            let file = &import[..import.find('\'').unwrap()];
            assert!(names.contains(&file), "/ui/{name} imports {file}, which is not embedded");
        }
        let again = client.get(format!("{}/ui/{name}", srv.base)).header("if-none-match", &etag).send().await.unwrap();
        assert_eq!(again.status(), 304, "/ui/{name} with its ETag");
        let other =
            client.get(format!("{}/ui/{name}", srv.base)).header("if-none-match", "\"x\"").send().await.unwrap();
        assert_eq!(other.status(), 200, "/ui/{name} with another ETag");
    }
    for asset in ["style.css", "app.js", "favicon.svg"] {
        assert!(html.contains(&format!("/ui/{asset}")), "the page loads /ui/{asset}");
    }

    // The examples are the repository's own files, byte for byte.
    let acc = client.get(format!("{}/ui/example-acc.json", srv.base)).send().await.unwrap().text().await.unwrap();
    assert_eq!(acc, include_str!("../api/examples/acc.json"));
    // The scenarios the simulation opens on are the demo's, for the examples' own ids.
    let scenarios: serde_json::Value =
        client.get(format!("{}/ui/example-scenarios.json", srv.base)).send().await.unwrap().json().await.unwrap();
    let acc_id = hycbf::Automaton::from_json(hycbf::examples::ACC.as_bytes()).unwrap().id();
    let acc = scenarios.as_array().unwrap().iter().find(|s| s["case"] == "acc").expect("the ACC scenario");
    assert_eq!(acc["automaton_id"], acc_id);
    assert_eq!(acc["states"], serde_json::json!(["p", "v", "d"]));
    assert_eq!(acc["plane"], serde_json::json!(["v", "d"]));
    let demo = hycbf::demo::acc_scenario(hycbf::wire::ControllerDoc::SwitchAware);
    assert_eq!(acc["request"], serde_json::to_value(&demo).unwrap());
    assert_eq!(scenarios.as_array().unwrap().len(), hycbf::demo::CASES.len());

    for missing in ["nothing.js", "..%2Fsrc%2Flib.rs", "index.htm"] {
        let r = client.get(format!("{}/ui/{missing}", srv.base)).send().await.unwrap();
        assert_eq!(r.status(), 404, "/ui/{missing}");
        let body: serde_json::Value = r.json().await.unwrap();
        assert_eq!(body["error"]["code"], "not_found");
    }
    srv.shutdown().await;
}
