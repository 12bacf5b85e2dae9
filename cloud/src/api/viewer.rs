//! The map viewer, served by the binary itself: one page and one script, embedded at
//! build time (no files to install beside the service, nothing fetched from elsewhere).

use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

use super::ApiState;

const INDEX_HTML: &str = include_str!("../../viewer/index.html");
const VIEWER_JS: &str = include_str!("../../viewer/viewer.js");

pub fn router() -> Router<ApiState> {
    Router::new()
        .route("/", get(index))
        .route("/viewer.js", get(script))
}

async fn index() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        INDEX_HTML,
    )
}

async fn script() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        VIEWER_JS,
    )
}
