//! HTTP API beside the gRPC ingest: `/healthz`, `/metrics`, `/sessions`,
//! `/models/<id>/<file>` (bearer token) for edges fetching their encoder, the runs
//! ([`runs`]: status, map and trajectory, live feed) and the viewer at `/` ([`viewer`]).

pub mod runs;
pub mod viewer;

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Json, Router};

use crate::auth::TokenAuth;
use crate::metrics::Metrics;
use crate::models::{ModelDir, ModelFileError};
use crate::pipeline::Pipelines;
use crate::session::{SessionRegistry, SessionView};

#[derive(Clone)]
pub struct ApiState {
    pub sessions: Arc<SessionRegistry>,
    pub metrics: Arc<Metrics>,
    pub auth: Option<TokenAuth>,
    pub models: Option<Arc<ModelDir>>,
    pub pipelines: Option<Arc<Pipelines>>,
}

pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/metrics", get(metrics))
        .route("/sessions", get(sessions))
        .route("/models/{id}/{file}", get(model_file))
        .merge(runs::router())
        .merge(viewer::router())
        .with_state(state)
}

async fn metrics(State(state): State<ApiState>) -> impl IntoResponse {
    state
        .metrics
        .sessions_active
        .set(state.sessions.active() as i64);
    if let Some(p) = &state.pipelines {
        p.update_queue_metrics();
    }
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        state.metrics.render(),
    )
}

async fn model_file(
    State(state): State<ApiState>,
    Path((id, file)): Path<(String, String)>,
    headers: HeaderMap,
) -> axum::response::Response {
    let authorized = state.auth.as_ref().is_some_and(|auth| {
        auth.check_header(
            headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok()),
        )
    });
    if !authorized {
        return (
            StatusCode::UNAUTHORIZED,
            "invalid or missing bearer token\n",
        )
            .into_response();
    }
    let Some(models) = state.models.clone() else {
        return (
            StatusCode::NOT_FOUND,
            "this server has no --models directory\n",
        )
            .into_response();
    };
    let read = tokio::task::spawn_blocking(move || models.read(&id, &file)).await;
    match read {
        Ok(Ok((bytes, content_type))) => {
            ([(header::CONTENT_TYPE, content_type)], bytes).into_response()
        }
        Ok(Err(e @ ModelFileError::NotFound)) => {
            (StatusCode::NOT_FOUND, format!("{e}\n")).into_response()
        }
        Ok(Err(e @ ModelFileError::Corrupt(_))) => {
            (StatusCode::INTERNAL_SERVER_ERROR, format!("{e}\n")).into_response()
        }
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("{e}\n")).into_response(),
    }
}

async fn sessions(State(state): State<ApiState>) -> Json<Vec<SessionView>> {
    Json(state.sessions.views())
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::{Request, StatusCode};
    use tower::ServiceExt;

    fn state() -> ApiState {
        ApiState {
            sessions: Arc::new(SessionRegistry::default()),
            metrics: Arc::new(Metrics::new()),
            auth: TokenAuth::new("t0ken"),
            models: None,
            pipelines: None,
        }
    }

    async fn get_body(path: &str) -> (StatusCode, String) {
        let res = router(state())
            .oneshot(Request::get(path).body(Body::empty()).unwrap())
            .await
            .unwrap();
        let status = res.status();
        let bytes = axum::body::to_bytes(res.into_body(), 1 << 20)
            .await
            .unwrap();
        (status, String::from_utf8(bytes.to_vec()).unwrap())
    }

    #[tokio::test]
    async fn healthz_metrics_sessions() {
        assert_eq!(get_body("/healthz").await, (StatusCode::OK, "ok\n".into()));
        let (status, body) = get_body("/metrics").await;
        assert_eq!(status, StatusCode::OK);
        assert!(body.contains("semlink_sessions_active"), "{body}");
        assert!(body.contains("semlink_decode_seconds"), "{body}");
        assert_eq!(get_body("/sessions").await, (StatusCode::OK, "[]".into()));
        assert_eq!(get_body("/nope").await.0, StatusCode::NOT_FOUND);
        assert_eq!(
            get_body("/models/m1/manifest.json").await.0,
            StatusCode::UNAUTHORIZED
        );
    }
}
