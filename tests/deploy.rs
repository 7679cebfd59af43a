//! The Kubernetes manifests in `deploy/k8s` describe a server that starts: the ConfigMap's
//! `serve.toml` and `robots.toml`, with the Secret's token files mounted where the Deployment
//! mounts them, are what `elbowroom serve` is started with here (on the shared store when
//! `redis-server` is installed, as the pods are), and the result answers as the manifests
//! promise: the readiness probe's `grpc.health.v1` without a token, the robots with one, nothing
//! without. The YAML is read by the block scalars and flow entries it is written with; a
//! manifest rewritten in another YAML style fails here loudly rather than passing unread.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use elbowroom::service::pb;
use elbowroom::service::pb::robots_client::RobotsClient;
use tonic::transport::Channel;
use tonic::{Code, Request};

use crate::util::redis::RedisServer;
use crate::util::server::spawn_serve_with;

fn manifest(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("deploy/k8s")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The literal block scalar `key: |` of `yaml`, its indentation removed.
fn block(yaml: &str, key: &str) -> String {
    let mut lines = yaml.lines();
    let head = lines
        .by_ref()
        .find(|l| l.trim() == format!("{key}: |"))
        .unwrap_or_else(|| panic!("no block `{key}: |`"));
    let outer = head.len() - head.trim_start().len();
    let body: Vec<&str> = lines
        .take_while(|l| l.trim().is_empty() || l.len() - l.trim_start().len() > outer)
        .collect();
    let indent = body
        .iter()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.len() - l.trim_start().len())
        .min()
        .expect("the block is not empty");
    body.iter()
        .map(|l| l.get(indent..).unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The `key: "value"` entries under the Secret's `stringData:` (comments after them allowed).
fn string_data(yaml: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut inside = false;
    for l in yaml.lines() {
        if l.trim() == "stringData:" {
            inside = true;
            continue;
        }
        if inside {
            if !l.starts_with(' ') {
                break;
            }
            let (k, v) = l.trim().split_once(": ").expect("a `key: value` entry");
            // A double-quoted value (no escapes in these), a comment after it.
            let v = v
                .strip_prefix('"')
                .and_then(|v| v.split_once('"'))
                .map(|(v, _)| v)
                .expect("a double-quoted value");
            out.insert(k.to_owned(), v.to_owned());
        }
    }
    out
}

/// The Deployment's `- {key: K, path: P}` items of the tokens volume, and its mount path.
fn token_items(deployment: &str) -> (String, Vec<(String, String)>) {
    let mount = deployment
        .lines()
        .find(|l| l.contains("name: tokens, mountPath:"))
        .and_then(|l| l.split("mountPath: ").nth(1))
        .and_then(|r| r.split(',').next())
        .expect("the tokens volume is mounted")
        .trim()
        .to_owned();
    let items = deployment
        .lines()
        .filter_map(|l| {
            let l = l.trim().strip_prefix("- {key: ")?;
            let (k, rest) = l.split_once(", path: ")?;
            Some((k.to_owned(), rest.trim_end_matches('}').to_owned()))
        })
        .collect();
    (mount, items)
}

fn authed<T>(msg: T, token: &str) -> Request<T> {
    let mut r = Request::new(msg);
    r.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    r
}

#[tokio::test]
async fn the_kubernetes_config_starts_a_server_that_answers_as_the_manifests_say() {
    let (config, deployment, secret) = (
        manifest("configmap.yaml"),
        manifest("deployment.yaml"),
        manifest("secret.yaml"),
    );
    let dir = std::env::temp_dir().join(format!("elbowroom-deploy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let etc = dir.join("etc");
    std::fs::create_dir_all(&etc).unwrap();
    // The pod's /etc/elbowroom, here: the ConfigMap's files and the Secret's token files at the
    // paths the Deployment mounts them.
    let here = |text: &str| text.replace("/etc/elbowroom", etc.to_str().unwrap());
    let serve = block(&config, "serve.toml");
    std::fs::write(etc.join("serve.toml"), here(&serve)).unwrap();
    std::fs::write(etc.join("robots.toml"), block(&config, "robots.toml")).unwrap();
    let secrets = string_data(&secret);
    let (mount, items) = token_items(&deployment);
    assert_eq!(mount, "/etc/elbowroom/tokens");
    assert!(!items.is_empty(), "the Deployment mounts no token");
    let tokens_dir = Path::new(&here(&mount)).to_owned();
    std::fs::create_dir_all(&tokens_dir).unwrap();
    for (key, path) in &items {
        let value = secrets
            .get(key)
            .unwrap_or_else(|| panic!("the Secret has no key {key:?} the Deployment mounts"));
        std::fs::write(tokens_dir.join(path), value).unwrap();
        assert!(
            serve.contains(&format!("{mount}/{path}")),
            "serve.toml reads no token from {mount}/{path}"
        );
    }
    // The Deployment's `--store $(STORE_URL)` and the trial Redis's password.
    for key in ["store-url", "redis-password"] {
        assert!(secrets.contains_key(key), "the Secret has no {key:?}");
        assert!(
            deployment.contains(&format!("key: {key}"))
                || manifest("redis.yaml").contains(&format!("key: {key}")),
            "no manifest reads the Secret's {key:?}"
        );
    }
    // The port the probes and Services use is the one serve.toml listens on.
    assert!(serve.contains("addr = \"0.0.0.0:50051\""), "{serve}");
    assert!(deployment.contains("containerPort: 50051"));
    assert!(deployment.contains("grpc: {port: 50051}"));

    let redis = RedisServer::start("deploy");
    let store = redis.as_ref().map(|r| r.url());
    let args: Vec<&str> = match &store {
        Some(url) => vec!["--store", url.as_str()],
        None => vec!["--ephemeral"],
    };
    let (mut child, addr) = spawn_serve_with(&etc.join("serve.toml"), &args);
    let ch = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .unwrap();
    // The probe sends no token.
    let health = tonic_health::pb::health_client::HealthClient::new(ch.clone())
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        health.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let mut robots = RobotsClient::new(ch);
    let e = robots
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{}", e.message());
    for (key, _) in &items {
        let listed: Vec<String> = robots
            .list_robots(authed(pb::ListRobotsRequest {}, &secrets[key]))
            .await
            .unwrap_or_else(|e| panic!("token {key:?}: {e}"))
            .into_inner()
            .robots
            .into_iter()
            .map(|r| r.name)
            .collect();
        assert!(
            listed.iter().any(|n| n == "cell-1-arm"),
            "token {key:?} lists {listed:?}"
        );
    }
    let _ = child.kill();
    let _ = child.wait();
    let _ = std::fs::remove_dir_all(&dir);
}
