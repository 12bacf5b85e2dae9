//! Binds gRPC and HTTP on one port and one tokio runtime: requests with
//! `content-type: application/grpc` go to tonic, the rest to the axum API.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use semlink_proto::pb::uplink_server::UplinkServer;
use tokio::net::TcpListener;

use crate::api::{self, ApiState};
use crate::auth::TokenAuth;
use crate::codec::learned::CodecCache;
use crate::ingest::UplinkService;
use crate::limits::Limits;
use crate::metrics::Metrics;
use crate::models::ModelDir;
use crate::pipeline::live_map::MapSettings;
use crate::pipeline::Pipelines;
use crate::session::SessionRegistry;
use crate::tls::{self, TlsFiles, TlsListener};
use crate::{CloudError, CloudResult};

pub struct ServerConfig {
    pub listen: SocketAddr,
    /// The shared token: opens every robot's sessions.
    pub token: Option<String>,
    /// `robot_id sha256_hex` lines: each token opens only its robot; re-read on SIGHUP.
    pub robot_tokens: Option<PathBuf>,
    pub out: PathBuf,
    pub max_diff_ns: u64,
    /// Served to edges at /models/<id>/<file>; the learned codec's decoders come from here.
    pub models: Option<PathBuf>,
    /// Track every run's frames and write OUT/<robot>/run-<id>/trajectory.txt.
    pub localize: bool,
    /// Also segment every run and fuse it into a live semantic map (implies `localize`).
    pub map: Option<MapSettings>,
    /// TLS (and with a client CA, mutual TLS) on the port; plaintext when `None`.
    pub tls: Option<TlsFiles>,
    /// Sessions and runs at most (RESOURCE_EXHAUSTED beyond).
    pub limits: Limits,
    /// A run no session has fed for this long is finished (its worker ends).
    pub run_idle: std::time::Duration,
}

/// Serves until `shutdown` resolves, then finishes open streams.
pub async fn serve(
    cfg: ServerConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> CloudResult<()> {
    let auth = TokenAuth::from_config(cfg.token.as_deref(), cfg.robot_tokens.as_deref())?;
    reload_on_sighup(auth.clone());
    std::fs::create_dir_all(&cfg.out)
        .map_err(|e| CloudError::Internal(format!("{}: {e}", cfg.out.display())))?;
    let metrics = Arc::new(Metrics::new());
    let sessions = Arc::new(SessionRegistry::default());
    let pipelines = Arc::new(
        Pipelines::new(
            cfg.out.clone(),
            cfg.max_diff_ns,
            Arc::clone(&metrics),
            cfg.localize,
        )
        .with_map(cfg.map.clone())?
        .with_limits(cfg.limits),
    );
    {
        let pipelines = Arc::clone(&pipelines);
        let idle = cfg.run_idle;
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
                pipelines.reap(idle);
            }
        });
    }
    let uplink = UplinkService {
        auth: auth.clone(),
        pipelines: Arc::clone(&pipelines),
        sessions: Arc::clone(&sessions),
        metrics: Arc::clone(&metrics),
        codecs: cfg.models.clone().map(|dir| Arc::new(CodecCache::new(dir))),
        limits: cfg.limits,
    };
    let grpc =
        tonic::service::Routes::new(UplinkServer::new(uplink).max_decoding_message_size(64 << 20))
            .into_axum_router();
    let models = cfg.models.clone().map(|dir| Arc::new(ModelDir::new(dir)));
    let app = api::router(ApiState {
        sessions,
        metrics,
        auth: Some(auth),
        models,
        pipelines: Some(pipelines),
    })
    .merge(grpc);
    // Before binding: a bad certificate ends the start with its reason.
    let tls_config = cfg.tls.as_ref().map(tls::server_config).transpose()?;
    let listener = TcpListener::bind(cfg.listen)
        .await
        .map_err(|e| CloudError::Internal(format!("cannot listen on {}: {e}", cfg.listen)))?;
    let local = listener
        .local_addr()
        .map_err(|e| CloudError::Internal(e.to_string()))?;
    let served = match tls_config {
        Some(config) => {
            let mutual = cfg.tls.as_ref().is_some_and(|t| t.client_ca.is_some());
            tracing::info!(%local, out = %cfg.out.display(), mutual, "semlink-cloud serving gRPC and HTTP over TLS");
            let listener = TlsListener::new(listener, config)
                .map_err(|e| CloudError::Internal(e.to_string()))?;
            // tap_io: axum's ConnectInfo<SocketAddr> for a listener of its own kind.
            axum::serve(
                axum::serve::ListenerExt::tap_io(listener, |_| {}),
                app.into_make_service_with_connect_info::<SocketAddr>(),
            )
            .with_graceful_shutdown(shutdown)
            .await
        }
        None => {
            tracing::info!(%local, out = %cfg.out.display(), "semlink-cloud serving gRPC and HTTP");
            axum::serve(
                listener,
                app.into_make_service_with_connect_info::<SocketAddr>(),
            )
            .with_graceful_shutdown(shutdown)
            .await
        }
    };
    served.map_err(|e| CloudError::Internal(e.to_string()))
}

/// Re-reads the robot-token file on each SIGHUP (`systemctl reload`); a file
/// that does not parse is logged and the tokens in use are kept. Handled even
/// without a file, so that a reload never ends the service.
fn reload_on_sighup(auth: TokenAuth) {
    use tokio::signal::unix::{signal, SignalKind};
    let mut hangups = match signal(SignalKind::hangup()) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(error = %e, "no SIGHUP handler: robot tokens load only at start");
            return;
        }
    };
    tokio::spawn(async move {
        while hangups.recv().await.is_some() {
            match auth.reload() {
                Ok(None) => tracing::info!("SIGHUP: no --robot-tokens file to reload"),
                Ok(Some(robots)) => tracing::info!(robots, "SIGHUP: robot tokens reloaded"),
                Err(e) => {
                    tracing::error!(error = %e, "SIGHUP: robot tokens not reloaded, keeping the previous ones")
                }
            }
        }
    });
}
