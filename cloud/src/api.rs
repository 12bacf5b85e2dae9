//! HTTP API beside the gRPC ingest: `/healthz`, `/metrics`, `/sessions`.

use std::sync::Arc;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Json, Router};

use crate::metrics::Metrics;
use crate::session::{SessionRegistry, SessionView};

#[derive(Clone)]
pub struct ApiState {
    pub sessions: Arc<SessionRegistry>,
    pub metrics: Arc<Metrics>,
}

pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/metrics", get(metrics))
        .route("/sessions", get(sessions))
        .with_state(state)
}

async fn metrics(State(state): State<ApiState>) -> impl IntoResponse {
    state
        .metrics
        .sessions_active
        .set(state.sessions.active() as i64);
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        state.metrics.render(),
    )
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
    }
}
