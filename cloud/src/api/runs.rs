//! The runs API: `/runs`, `/runs/{robot}/{run}` (status), the run's current map and
//! trajectory as files (`map.ply`, `map.ot`, `map.png`, `trajectory.txt`: consistent
//! snapshots, taken under the map's lock), and `/runs/{robot}/{run}/feed`, a
//! Server-Sent Events stream of map changes and poses for the viewer. A bearer token
//! (header, or `?token=` for the browser); a robot's own token sees only its runs.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use tokio_stream::wrappers::ReceiverStream;

use super::ApiState;
use crate::auth::Access;
use crate::localize::trajectory::{format_line, StampedPose};
use crate::pipeline::live_map::live_render;
use crate::pipeline::run_view::RunView;

/// How often a feed connection looks for changes.
pub const FEED_TICK: Duration = Duration::from_millis(200);
/// Events a slow viewer may have queued before the feed waits for it.
pub const FEED_QUEUE: usize = 16;

pub fn router() -> Router<ApiState> {
    Router::new()
        .route("/runs", get(list))
        .route("/runs/{robot}/{run}", get(status))
        .route("/runs/{robot}/{run}/feed", get(feed))
        .route("/runs/{robot}/{run}/{file}", get(file))
}

#[derive(Deserialize)]
pub struct TokenQuery {
    token: Option<String>,
}

fn access(state: &ApiState, headers: &HeaderMap, q: &TokenQuery) -> Result<Access, Response> {
    let header = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    state
        .auth
        .as_ref()
        .and_then(|a| a.http_access(header, q.token.as_deref()))
        .ok_or_else(|| {
            (
                StatusCode::UNAUTHORIZED,
                "invalid or missing bearer token (header, or ?token=)\n",
            )
                .into_response()
        })
}

fn opens(access: &Access, robot: &str) -> bool {
    match access {
        Access::AnyRobot => true,
        Access::Robot(r) => r == robot,
    }
}

fn find(
    state: &ApiState,
    headers: &HeaderMap,
    q: &TokenQuery,
    (robot, run): &(String, String),
) -> Result<Arc<RunView>, Response> {
    let access = access(state, headers, q)?;
    if !opens(&access, robot) {
        return Err((
            StatusCode::FORBIDDEN,
            format!("this token does not open robot `{robot}`\n"),
        )
            .into_response());
    }
    let not_found = || (StatusCode::NOT_FOUND, format!("no run {robot}/{run}\n")).into_response();
    let run: u64 = run.parse().map_err(|_| not_found())?;
    state
        .pipelines
        .as_ref()
        .and_then(|p| p.view(robot, run))
        .ok_or_else(not_found)
}

async fn list(
    State(state): State<ApiState>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
) -> Response {
    let access = match access(&state, &headers, &q) {
        Ok(a) => a,
        Err(r) => return r,
    };
    let views = state
        .pipelines
        .as_ref()
        .map(|p| p.views())
        .unwrap_or_default();
    let runs: Vec<_> = views
        .iter()
        .filter(|v| opens(&access, &v.robot_id))
        .map(|v| v.summary())
        .collect();
    Json(runs).into_response()
}

async fn status(
    State(state): State<ApiState>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    Path(key): Path<(String, String)>,
) -> Response {
    match find(&state, &headers, &q, &key) {
        Ok(view) => Json(view.status()).into_response(),
        Err(r) => r,
    }
}

async fn file(
    State(state): State<ApiState>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    Path((robot, run, file)): Path<(String, String, String)>,
) -> Response {
    let view = match find(&state, &headers, &q, &(robot, run)) {
        Ok(v) => v,
        Err(r) => return r,
    };
    // Rendering takes the map's lock for a few milliseconds: off the async threads.
    let rendered = tokio::task::spawn_blocking(move || render(&view, &file)).await;
    match rendered {
        Ok(Ok((content_type, bytes))) => {
            ([(header::CONTENT_TYPE, content_type)], bytes).into_response()
        }
        Ok(Err((code, why))) => (code, format!("{why}\n")).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("{e}\n")).into_response(),
    }
}

type Rendered = Result<(&'static str, Vec<u8>), (StatusCode, String)>;

fn render(view: &RunView, file: &str) -> Rendered {
    if file == "trajectory.txt" {
        let (_, poses) = view.poses_since(0);
        let mut text = format!(
            "# semlink-cloud run {}/{} ({} poses)\n# timestamp tx ty tz qx qy qz qw (camera to world)\n",
            view.robot_id,
            view.run_id,
            poses.len()
        );
        for p in &poses {
            text.push_str(&format_line(p));
        }
        return Ok(("text/plain; charset=utf-8", text.into_bytes()));
    }
    let Some(live) = &view.map else {
        return Err((
            StatusCode::NOT_FOUND,
            format!("{file}: this server does not map (serve --map)"),
        ));
    };
    let internal = |e: String| (StatusCode::INTERNAL_SERVER_ERROR, e);
    let mapper = live.mapper.lock().unwrap_or_else(|e| e.into_inner());
    let map = mapper.tree();
    let mut bytes = Vec::new();
    let content_type = match file {
        "map.ply" => {
            map.write_ply_to(&mut bytes)
                .map_err(|e| internal(e.to_string()))?;
            "application/octet-stream"
        }
        "map.ot" => {
            map.write_color_ot_to(&mut bytes)
                .map_err(|e| internal(e.to_string()))?;
            "application/octet-stream"
        }
        "map.png" => {
            let (image, _) = map
                .render_top_down(&live_render(map))
                .map_err(|e| internal(e.to_string()))?;
            drop(mapper);
            image
                .write_to(
                    &mut std::io::Cursor::new(&mut bytes),
                    image::ImageFormat::Png,
                )
                .map_err(|e| internal(e.to_string()))?;
            "image/png"
        }
        _ => {
            return Err((
                StatusCode::NOT_FOUND,
                format!("{file}: a run has map.ply, map.ot, map.png and trajectory.txt"),
            ))
        }
    };
    Ok((content_type, bytes))
}

/// Poses for the viewer: `t, x, y, z, qx, qy, qz, qw` each; `reset` when the whole
/// trajectory was replaced (optimized after loop closure).
#[derive(Serialize)]
struct PoseEvent {
    reset: bool,
    poses: Vec<[f64; 8]>,
}

fn pose_row(p: &StampedPose) -> [f64; 8] {
    let t = p.world_from_camera.translation.vector;
    let q = p.world_from_camera.rotation.quaternion();
    [p.stamp_ns as f64 * 1e-9, t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

async fn feed(
    State(state): State<ApiState>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    Path(key): Path<(String, String)>,
) -> Response {
    let view = match find(&state, &headers, &q, &key) {
        Ok(v) => v,
        Err(r) => return r,
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Event, Infallible>>(FEED_QUEUE);
    tokio::spawn(async move {
        let mut have_map = 0u64;
        let mut have_poses = 0usize;
        let mut pose_version = None;
        loop {
            let mut events = Vec::new();
            if let Some(live) = &view.map {
                for delta in live.feed.since(have_map) {
                    have_map = delta.version;
                    events.push(Event::default().event("map").json_data(&*delta));
                }
            }
            let (version, fresh) = view.poses_since(have_poses);
            let reset = pose_version != Some(version);
            let fresh = if reset && have_poses > 0 {
                have_poses = 0;
                view.poses_since(0).1
            } else {
                fresh
            };
            pose_version = Some(version);
            if reset || !fresh.is_empty() {
                have_poses += fresh.len();
                let poses = fresh.iter().map(pose_row).collect();
                events.push(
                    Event::default()
                        .event("poses")
                        .json_data(PoseEvent { reset, poses }),
                );
            }
            events.push(Event::default().event("status").json_data(view.status()));
            for event in events.into_iter().flatten() {
                if tx.send(Ok(event)).await.is_err() {
                    return;
                }
            }
            tokio::time::sleep(FEED_TICK).await;
        }
    });
    Sse::new(ReceiverStream::new(rx))
        .keep_alive(KeepAlive::default())
        .into_response()
}
