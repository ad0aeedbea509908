//! `lore-ros2 node`: the ROS 2 node. It subscribes to colour, depth and detections, matches them by stamp, sends
//! each matched frame with its boxes to lore in one `ClassifyFrame` call and publishes the answers; its
//! services start teaching and observation sessions on one detected box, whose next views are cut out of
//! the frames and offered to the session until the server says it has enough.

use std::pin::pin;

use anyhow::anyhow;
use futures::StreamExt;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Server, ServiceMapping, ServiceTypeName,
};

use lore_client::TlsFiles;
use lore_vision::frame::Region;

use super::msgs::{
    Detection2DArray, EndSessionRequest, EndSessionResponse, Header, Image, ObservationBelief,
    StartObservationRequest, StartResponse, StartTeachRequest, TeachStatus, Viewpoint,
};
use super::pipeline::{self, Decoded, Lore, Track};
use super::sync::ApproxSync;
use super::Topics;

#[derive(clap::Args, Debug, Clone)]
pub struct NodeArgs {
    /// gRPC URL of lore (http:// or https://).
    #[arg(
        long,
        env = "LORE_GRPC_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub server: String,
    #[command(flatten)]
    pub topics: Topics,
    #[arg(long, env = "LORE_ROS_NODE_NAME", default_value = "lore")]
    pub node_name: String,
    /// Namespace of the node; relative topic names and the services resolve under it.
    #[arg(long, env = "LORE_ROS_NAMESPACE", default_value = "/")]
    pub namespace: String,
    /// DDS domain (ROS_DOMAIN_ID).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub domain_id: u16,
    /// Ranked categories asked per object.
    #[arg(long, default_value_t = 5)]
    pub top_k: u32,
}

/// A name as ROS resolves it: absolute as given, relative under the node's namespace.
fn resolve(namespace: &str, name: &str) -> String {
    if name.starts_with('/') {
        name.to_string()
    } else {
        format!("{}/{}", namespace.trim_end_matches('/'), name)
    }
}

fn ros_name(full: &str) -> anyhow::Result<Name> {
    Name::parse(full).map_err(|e| anyhow!("`{full}` is not a ROS name: {e:?}"))
}

/// Sensor inputs: best effort keeps a late frame from holding up the next one, and a best-effort reader
/// also matches reliable writers.
fn input_qos(depth: usize) -> QosProfile {
    QosProfile::subscription_default()
        .reliability_best_effort()
        .history(ros2_client::qos::History::KeepLast {
            depth: depth.max(1),
        })
}

fn output_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(ros2_client::qos::WhenFull::DEFAULT)
        .history(ros2_client::qos::History::KeepLast { depth: 10 })
}

fn service_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(ros2_client::qos::WhenFull::DEFAULT)
        .durability(ros2_client::qos::Durability::Volatile)
        .history(ros2_client::qos::History::KeepLast { depth: 10 })
}

struct Teaching {
    id: String,
    track: Track,
    category: String,
    instance: String,
    auto_commit: bool,
}

struct Observing {
    id: String,
    track: Track,
}

/// The node's state between frames.
struct State {
    lore: Lore,
    top_k: u32,
    /// The boxes of the latest matched frame, which the services pick from.
    latest: Vec<(usize, String, Region)>,
    teaching: Option<Teaching>,
    observing: Option<Observing>,
    output: Publisher<Detection2DArray>,
    teach_status: Publisher<TeachStatus>,
    belief: Publisher<ObservationBelief>,
}

fn pick(
    latest: &[(usize, String, Region)],
    detection_id: &str,
    box_index: i32,
) -> Result<Track, String> {
    if latest.is_empty() {
        return Err("no detections matched yet".into());
    }
    let found = if detection_id.is_empty() {
        latest
            .iter()
            .find(|(i, _, _)| i64::try_from(*i).ok() == Some(i64::from(box_index)))
    } else {
        latest.iter().find(|(_, id, _)| id == detection_id)
    };
    found
        .map(|(_, id, r)| Track {
            id: id.clone(),
            last: *r,
        })
        .ok_or_else(|| {
            format!(
                "no detection {} in the latest frame (ids: {})",
                if detection_id.is_empty() {
                    format!("at index {box_index}")
                } else {
                    format!("`{detection_id}`")
                },
                latest
                    .iter()
                    .map(|(_, id, _)| id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
}

impl State {
    async fn frame(&mut self, decoded: Decoded) {
        match pipeline::answer(&mut self.lore, &decoded, self.top_k).await {
            Ok(answered) => {
                if let Err(e) = self.output.publish(answered.message) {
                    tracing::warn!(error = ?e, "publishing the detections");
                }
            }
            Err(e) => tracing::warn!(error = %format!("{e:#}"), "classifying a frame"),
        }
        self.latest = decoded.boxes.clone();
        let header = decoded.detections.header.clone();
        if let Err(e) = self.teach_view(&decoded, &header).await {
            tracing::warn!(error = %format!("{e:#}"), "teaching session");
        }
        if let Err(e) = self.observe_view(&decoded, &header).await {
            tracing::warn!(error = %format!("{e:#}"), "observation session");
        }
    }

    async fn teach_view(&mut self, decoded: &Decoded, header: &Header) -> anyhow::Result<()> {
        let Some(teaching) = &mut self.teaching else {
            return Ok(());
        };
        let Some(region) = teaching.track.follow(decoded) else {
            tracing::info!(detection = %teaching.track.id, "taught object not in this frame");
            return Ok(());
        };
        let crop = pipeline::cut(&decoded.frame, region)?;
        let status = self.lore.add_teach_view(&teaching.id, &crop).await?;
        let mut message = TeachStatus {
            header: header.clone(),
            session_id: teaching.id.clone(),
            detection_id: teaching.track.id.clone(),
            category: teaching.category.clone(),
            instance: teaching.instance.clone(),
            state: status.state.clone(),
            captured: status.captured,
            selected: status.selected,
            capture_more: status.capture_more,
            stop: status.stop.clone(),
            committed: false,
            stored: 0,
        };
        if !status.capture_more && teaching.auto_commit {
            let committed = self.lore.commit_teach(&teaching.id).await?;
            tracing::info!(session = %teaching.id, stored = committed.stored, "teaching session committed");
            message.committed = true;
            message.stored = committed.stored;
            message.state = "committed".into();
            self.teaching = None;
        }
        self.teach_status
            .publish(message)
            .map_err(|e| anyhow!("publishing the teaching status: {e:?}"))
    }

    async fn observe_view(&mut self, decoded: &Decoded, header: &Header) -> anyhow::Result<()> {
        let Some(observing) = &mut self.observing else {
            return Ok(());
        };
        let Some(region) = observing.track.follow(decoded) else {
            return Ok(());
        };
        let crop = pipeline::cut(&decoded.frame, region)?;
        let mut belief = self.lore.add_observation_view(&observing.id, &crop).await?;
        let detection_id = observing.track.id.clone();
        let id = observing.id.clone();
        if belief.done {
            belief = self.lore.close_observation(&id).await?;
            belief.done = true;
            self.observing = None;
        }
        self.belief
            .publish(belief_message(header, &id, &detection_id, &belief))
            .map_err(|e| anyhow!("publishing the belief: {e:?}"))
    }

    async fn start_teach(&mut self, request: StartTeachRequest) -> StartResponse {
        let track = match pick(&self.latest, &request.detection_id, request.box_index) {
            Ok(t) => t,
            Err(message) => return refused(message),
        };
        if request.category.is_empty() {
            return refused("`category` is required".into());
        }
        if let Some(old) = self.teaching.take() {
            let _ = self.lore.abort_teach(&old.id).await;
        }
        match self
            .lore
            .open_teach(&request.category, &request.instance)
            .await
        {
            Ok(status) => {
                let response = StartResponse {
                    accepted: true,
                    session_id: status.id.clone(),
                    detection_id: track.id.clone(),
                    message: format!(
                        "teaching `{}` from detection `{}`",
                        request.category, track.id
                    ),
                };
                self.teaching = Some(Teaching {
                    id: status.id,
                    track,
                    category: request.category,
                    instance: request.instance,
                    auto_commit: request.auto_commit,
                });
                response
            }
            Err(e) => refused(format!("{e:#}")),
        }
    }

    async fn end_teach(&mut self, request: EndSessionRequest) -> EndSessionResponse {
        let Some(teaching) = self.teaching.take() else {
            return EndSessionResponse {
                ok: false,
                session_id: String::new(),
                message: "no teaching session".into(),
            };
        };
        let result = if request.commit {
            self.lore
                .commit_teach(&teaching.id)
                .await
                .map(|c| format!("committed: {} views stored", c.stored))
        } else {
            self.lore
                .abort_teach(&teaching.id)
                .await
                .map(|_| "aborted".to_string())
        };
        match result {
            Ok(message) => EndSessionResponse {
                ok: true,
                session_id: teaching.id,
                message,
            },
            Err(e) => EndSessionResponse {
                ok: false,
                session_id: teaching.id,
                message: format!("{e:#}"),
            },
        }
    }

    async fn start_observation(&mut self, request: StartObservationRequest) -> StartResponse {
        let track = match pick(&self.latest, &request.detection_id, request.box_index) {
            Ok(t) => t,
            Err(message) => return refused(message),
        };
        if let Some(old) = self.observing.take() {
            let _ = self.lore.close_observation(&old.id).await;
        }
        match self.lore.open_observation().await {
            Ok(id) => {
                let response = StartResponse {
                    accepted: true,
                    session_id: id.clone(),
                    detection_id: track.id.clone(),
                    message: format!("observing detection `{}`", track.id),
                };
                self.observing = Some(Observing { id, track });
                response
            }
            Err(e) => refused(format!("{e:#}")),
        }
    }

    async fn end_observation(&mut self) -> EndSessionResponse {
        let Some(observing) = self.observing.take() else {
            return EndSessionResponse {
                ok: false,
                session_id: String::new(),
                message: "no observation session".into(),
            };
        };
        match self.lore.close_observation(&observing.id).await {
            Ok(belief) => EndSessionResponse {
                ok: true,
                session_id: observing.id,
                message: format!(
                    "closed after {} views: {} ({:.3})",
                    belief.views, belief.category, belief.confidence
                ),
            },
            Err(e) => EndSessionResponse {
                ok: false,
                session_id: observing.id,
                message: format!("{e:#}"),
            },
        }
    }
}

fn refused(message: String) -> StartResponse {
    StartResponse {
        accepted: false,
        message,
        ..Default::default()
    }
}

fn belief_message(
    header: &Header,
    id: &str,
    detection_id: &str,
    belief: &lore_proto::pb::Belief,
) -> ObservationBelief {
    ObservationBelief {
        header: header.clone(),
        session_id: id.into(),
        detection_id: detection_id.into(),
        views: belief.views,
        category: belief.category.clone(),
        confidence: belief.confidence,
        instance: belief.instance.clone(),
        instance_confidence: belief.instance_confidence,
        unknown: belief.unknown,
        new_instance: belief.new_instance,
        entropy: belief.entropy,
        done: belief.done,
        stop_reason: belief.stop_reason.clone(),
        has_next_view: belief.next_view.is_some(),
        next_view: belief
            .next_view
            .map(|v| Viewpoint {
                azimuth_deg: v.azimuth_deg,
                elevation_deg: v.elevation_deg,
            })
            .unwrap_or_default(),
    }
}

fn server<Req, Resp>(
    node: &mut Node,
    name: &str,
    type_name: &str,
) -> anyhow::Result<Server<Req, Resp>>
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    node.create_server::<Req, Resp>(
        ServiceMapping::Enhanced,
        &ros_name(name)?,
        &ServiceTypeName::new("lore_msgs", type_name),
        service_qos(),
        service_qos(),
    )
    .map_err(|e| anyhow!("creating the service {name}: {e:?}"))
}

/// Runs the node until Ctrl-C or SIGTERM.
pub fn run(args: &NodeArgs, tls: &TlsFiles, api_key: Option<&str>) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("lore-ros2")
        .build()?;
    let lore = runtime.block_on(Lore::connect(&args.server, tls, api_key))?;
    let context = Context::with_options(ContextOptions::new().domain_id(args.domain_id))
        .map_err(|e| anyhow!("starting DDS on domain {}: {e:?}", args.domain_id))?;
    let node_name = NodeName::new(&args.namespace, &args.node_name).map_err(|e| {
        anyhow!(
            "`{}` in `{}` is no node name: {e:?}",
            args.node_name,
            args.namespace
        )
    })?;
    let private = resolve(&args.namespace, &args.node_name);
    let mut node = context
        .new_node(node_name, NodeOptions::new().enable_rosout(true))
        .map_err(|e| anyhow!("creating the node: {e:?}"))?;
    let spinner = node
        .spinner()
        .map_err(|e| anyhow!("starting the node's spinner: {e:?}"))?;
    // The spinner answers ROS graph and parameter traffic; it runs on its own thread, away from the gRPC
    // calls.
    std::thread::Builder::new()
        .name("ros2-spinner".into())
        .spawn(move || {
            if let Err(e) = futures::executor::block_on(spinner.spin()) {
                tracing::error!(error = ?e, "ROS 2 spinner stopped");
            }
        })?;

    let topics = &args.topics;
    let topic = |node: &mut Node, name: &str, package: &str, type_name: &str, qos: &QosProfile| {
        let full = resolve(&args.namespace, name);
        node.create_topic(
            &ros_name(&full)?,
            MessageTypeName::new(package, type_name),
            qos,
        )
        .map_err(|e| anyhow!("creating the topic {full}: {e:?}"))
    };
    let in_qos = input_qos(topics.sync_queue);
    let colour_topic = topic(
        &mut node,
        &topics.color_topic,
        "sensor_msgs",
        "Image",
        &in_qos,
    )?;
    let depth_topic = topic(
        &mut node,
        &topics.depth_topic,
        "sensor_msgs",
        "Image",
        &in_qos,
    )?;
    let detections_topic = topic(
        &mut node,
        &topics.detections_topic,
        "vision_msgs",
        "Detection2DArray",
        &in_qos,
    )?;
    let subscribe_err = |e| anyhow!("subscribing: {e:?}");
    let colour = node
        .create_subscription::<Image>(&colour_topic, None)
        .map_err(subscribe_err)?;
    let depth = node
        .create_subscription::<Image>(&depth_topic, None)
        .map_err(subscribe_err)?;
    let detections = node
        .create_subscription::<Detection2DArray>(&detections_topic, None)
        .map_err(subscribe_err)?;
    let out_qos = output_qos();
    let output_topic = topic(
        &mut node,
        &topics.output_topic,
        "vision_msgs",
        "Detection2DArray",
        &out_qos,
    )?;
    let teach_topic = topic(
        &mut node,
        &format!("{private}/teach_status"),
        "lore_msgs",
        "TeachStatus",
        &out_qos,
    )?;
    let belief_topic = topic(
        &mut node,
        &format!("{private}/observation"),
        "lore_msgs",
        "ObservationBelief",
        &out_qos,
    )?;
    let publish_err = |e| anyhow!("advertising: {e:?}");
    let output = node
        .create_publisher::<Detection2DArray>(&output_topic, None)
        .map_err(publish_err)?;
    let teach_status = node
        .create_publisher::<TeachStatus>(&teach_topic, None)
        .map_err(publish_err)?;
    let belief = node
        .create_publisher::<ObservationBelief>(&belief_topic, None)
        .map_err(publish_err)?;
    let start_teach = server::<StartTeachRequest, StartResponse>(
        &mut node,
        &format!("{private}/start_teach"),
        "StartTeach",
    )?;
    let end_teach = server::<EndSessionRequest, EndSessionResponse>(
        &mut node,
        &format!("{private}/end_teach"),
        "EndSession",
    )?;
    let start_observation = server::<StartObservationRequest, StartResponse>(
        &mut node,
        &format!("{private}/start_observation"),
        "StartObservation",
    )?;
    let end_observation = server::<EndSessionRequest, EndSessionResponse>(
        &mut node,
        &format!("{private}/end_observation"),
        "EndSession",
    )?;

    let mut state = State {
        lore,
        top_k: args.top_k,
        latest: Vec::new(),
        teaching: None,
        observing: None,
        output,
        teach_status,
        belief,
    };
    let mut sync = ApproxSync::<Image, Image, Detection2DArray>::new(
        topics.sync_tolerance_ms as i64 * 1_000_000,
        topics.sync_queue,
    );
    tracing::info!(
        node = %private,
        domain = args.domain_id,
        colour = %resolve(&args.namespace, &topics.color_topic),
        depth = %resolve(&args.namespace, &topics.depth_topic),
        detections = %resolve(&args.namespace, &topics.detections_topic),
        output = %resolve(&args.namespace, &topics.output_topic),
        "ROS 2 node running"
    );
    runtime.block_on(async {
        let mut colour = pin!(colour.async_stream());
        let mut depth = pin!(depth.async_stream());
        let mut detections = pin!(detections.async_stream());
        let mut start_teach_requests = pin!(start_teach.receive_request_stream());
        let mut end_teach_requests = pin!(end_teach.receive_request_stream());
        let mut start_observation_requests = pin!(start_observation.receive_request_stream());
        let mut end_observation_requests = pin!(end_observation.receive_request_stream());
        let mut shutdown = pin!(lore_client::shutdown_signal());
        loop {
            let matched = tokio::select! {
                _ = &mut shutdown => break,
                Some(m) = colour.next() => match m {
                    Ok((image, _)) => sync.push_colour(image.header.stamp.nanos(), image),
                    Err(e) => { tracing::warn!(error = ?e, "reading colour"); continue }
                },
                Some(m) = depth.next() => match m {
                    Ok((image, _)) => sync.push_depth(image.header.stamp.nanos(), image),
                    Err(e) => { tracing::warn!(error = ?e, "reading depth"); continue }
                },
                Some(m) = detections.next() => match m {
                    Ok((array, _)) => sync.push_detections(array.header.stamp.nanos(), array),
                    Err(e) => { tracing::warn!(error = ?e, "reading detections"); continue }
                },
                Some(r) = start_teach_requests.next() => {
                    if let Ok((id, request)) = r {
                        let response = state.start_teach(request).await;
                        tracing::info!(accepted = response.accepted, message = %response.message, "start_teach");
                        if let Err(e) = start_teach.async_send_response(id, response).await {
                            tracing::warn!(error = ?e, "answering start_teach");
                        }
                    }
                    continue
                },
                Some(r) = end_teach_requests.next() => {
                    if let Ok((id, request)) = r {
                        let response = state.end_teach(request).await;
                        if let Err(e) = end_teach.async_send_response(id, response).await {
                            tracing::warn!(error = ?e, "answering end_teach");
                        }
                    }
                    continue
                },
                Some(r) = start_observation_requests.next() => {
                    if let Ok((id, request)) = r {
                        let response = state.start_observation(request).await;
                        if let Err(e) = start_observation.async_send_response(id, response).await {
                            tracing::warn!(error = ?e, "answering start_observation");
                        }
                    }
                    continue
                },
                Some(r) = end_observation_requests.next() => {
                    if let Ok((id, _request)) = r {
                        let response = state.end_observation().await;
                        if let Err(e) = end_observation.async_send_response(id, response).await {
                            tracing::warn!(error = ?e, "answering end_observation");
                        }
                    }
                    continue
                },
            };
            for m in matched {
                match pipeline::decode(m) {
                    Ok(decoded) => state.frame(decoded).await,
                    Err(skip) => tracing::warn!(%skip, "skipping a frame"),
                }
            }
        }
    });
    node.stop_spinner();
    let counts = sync.counts;
    tracing::info!(
        matched = counts.matched,
        unmatched = counts.unmatched_detections,
        overflowed = counts.overflowed,
        "ROS 2 node stopped"
    );
    drop(context);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_under_the_namespace() {
        assert_eq!(resolve("/", "detections"), "/detections");
        assert_eq!(resolve("/robot", "detections"), "/robot/detections");
        assert_eq!(resolve("/robot", "/camera/image"), "/camera/image");
    }

    #[test]
    fn picks_by_id_or_index() {
        let r = Region {
            x: 0,
            y: 0,
            width: 10,
            height: 10,
        };
        let latest = vec![(0, "a".to_string(), r), (1, "b".to_string(), r)];
        assert_eq!(pick(&latest, "b", 0).unwrap().id, "b");
        assert_eq!(pick(&latest, "", 1).unwrap().id, "b");
        assert!(pick(&latest, "c", 0).is_err());
        assert!(pick(&[], "", 0).is_err());
        assert!(super::super::convert::iou(&r, &r) > 0.99);
    }
}
