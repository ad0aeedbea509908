//! `lore-ros2 node` against a real server over real DDS on loopback: the test participant publishes frames with
//! Washington crops in them and reads lore's detections back; then teaches a new object over the node's
//! service and sees it recognised.

use std::time::{Duration, Instant};

use lore_ros2::msgs::{
    Detection2DArray, EndSessionRequest, EndSessionResponse, Image, ObservationBelief,
    StartObservationRequest, StartResponse, StartTeachRequest, TeachStatus,
};
use ros2_client::{Name, Publisher, ServiceMapping, ServiceTypeName, Subscription};

use crate::harness::{
    every, exclusive, random_domain, reliable, views, wait_for, washington, NodeProcess,
    Participant, Scene, Server,
};

struct Camera {
    colour: Publisher<Image>,
    depth: Publisher<Image>,
    detections: Publisher<Detection2DArray>,
    output: Subscription<Detection2DArray>,
    stamp: i64,
}

impl Camera {
    fn new(p: &mut Participant) -> Self {
        let colour = p.topic("/camera/color/image_raw", "sensor_msgs", "Image");
        let depth = p.topic(
            "/camera/aligned_depth_to_color/image_raw",
            "sensor_msgs",
            "Image",
        );
        let detections = p.topic("/detections", "vision_msgs", "Detection2DArray");
        let output = p.topic("/lore/detections", "vision_msgs", "Detection2DArray");
        Self {
            colour: p.node.create_publisher(&colour, None).unwrap(),
            depth: p.node.create_publisher(&depth, None).unwrap(),
            detections: p.node.create_publisher(&detections, None).unwrap(),
            output: p.node.create_subscription(&output, None).unwrap(),
            stamp: 1_700_000_000_000_000_000,
        }
    }

    /// Publishes one frame as a camera and detector would (same stamp on all three); returns the stamp.
    fn publish(&mut self, scene: &Scene) -> i64 {
        self.stamp += 100_000_000;
        let (colour, depth, detections) = scene.messages(self.stamp);
        self.colour.publish(colour).unwrap();
        self.depth.publish(depth).unwrap();
        self.detections.publish(detections).unwrap();
        self.stamp
    }

    /// Publishes `scene` every 300 ms until an answer to one of those frames comes back.
    fn answer(&mut self, scene: &Scene, node: &mut NodeProcess) -> Detection2DArray {
        let mut sent = Vec::new();
        let mut last = Instant::now() - Duration::from_secs(1);
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            while let Ok(Some((m, _))) = self.output.take() {
                if sent.contains(&m.header.stamp.nanos()) {
                    return m;
                }
            }
            if last.elapsed() > Duration::from_millis(300) {
                node.assert_running();
                last = Instant::now();
                sent.push(self.publish(scene));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("no answer from the node:\n{}", node.log_text())
    }
}

fn top_class(array: &Detection2DArray, id: &str) -> String {
    let d = array
        .detections
        .iter()
        .find(|d| d.id == id)
        .unwrap_or_else(|| panic!("no detection `{id}` in {array:?}"));
    d.results
        .first()
        .map(|r| r.hypothesis.class_id.clone())
        .unwrap_or_default()
}

#[test]
fn the_node_labels_the_detected_objects() {
    let Some(data) = washington() else { return };
    let _one = exclusive();
    let server = Server::start();
    server.teach("apple", &every(&views(&data, "apple", 1), 2, 12));
    server.teach("ball", &every(&views(&data, "ball", 1), 4, 12));
    server.teach("banana", &every(&views(&data, "banana", 1), 2, 10));
    server.settle();
    let domain = random_domain();
    let mut node = NodeProcess::start(&server.grpc_url(), domain, &[]);
    let mut participant = Participant::new(domain);
    let mut camera = Camera::new(&mut participant);

    // Views the server was not taught: another camera height, or the frames between the taught ones.
    let apple = views(&data, "apple", 2)[3].clone();
    let ball = views(&data, "ball", 2)[5].clone();
    let banana = views(&data, "banana", 1)[3].clone();
    let scene = Scene::compose(&[("apple-7", &apple), ("", &ball), ("banana", &banana)]);
    let answer = camera.answer(&scene, &mut node);

    assert_eq!(answer.detections.len(), 3, "{answer:?}");
    assert_eq!(answer.header.frame_id, "camera");
    // A detection without an id goes by its index.
    assert_eq!(top_class(&answer, "apple-7"), "apple", "{answer:?}");
    assert_eq!(top_class(&answer, "1"), "ball", "{answer:?}");
    assert_eq!(top_class(&answer, "banana"), "banana", "{answer:?}");
    for (d, (_, region)) in answer.detections.iter().zip(&scene.boxes) {
        assert!(
            (d.bbox.size_x - f64::from(region.width)).abs() < 1e-9,
            "the box is the input's"
        );
        let top = &d.results[0].hypothesis;
        assert!((0.0..=1.0).contains(&top.score), "{top:?}");
        // The novelty levels come as hypotheses a ROS tool can show.
        let classes: Vec<&str> = d
            .results
            .iter()
            .map(|r| r.hypothesis.class_id.as_str())
            .collect();
        assert!(classes.contains(&"unknown"), "{classes:?}");
        assert!(classes.contains(&"new_instance"), "{classes:?}");
        // Every score is a probability, the novelty ones included.
        for r in &d.results {
            let h = &r.hypothesis;
            assert!((0.0..=1.0).contains(&h.score), "a probability: {h:?}");
        }
        let score_of = |class: &str| {
            d.results
                .iter()
                .find(|r| r.hypothesis.class_id == class)
                .map(|r| r.hypothesis.score)
                .unwrap()
        };
        assert!(
            score_of("new_instance") >= score_of("unknown"),
            "an object of no learned category is no learned instance: {:?}",
            d.results
        );
    }
    camera.publish(&scene);
    node.assert_running();
}

#[test]
fn a_tutor_teaches_a_new_object_over_the_service() {
    let Some(data) = washington() else { return };
    let _one = exclusive();
    let server = Server::start();
    server.teach("apple", &every(&views(&data, "apple", 1), 2, 12));
    server.teach("ball", &every(&views(&data, "ball", 1), 4, 12));
    server.settle();
    let domain = random_domain();
    let mut node = NodeProcess::start(&server.grpc_url(), domain, &[]);
    let mut participant = Participant::new(domain);
    let mut camera = Camera::new(&mut participant);
    let status_topic = participant.topic("/lore/teach_status", "lore_msgs", "TeachStatus");
    let status: Subscription<TeachStatus> = participant
        .node
        .create_subscription(&status_topic, None)
        .unwrap();
    let start = participant
        .node
        .create_client::<StartTeachRequest, StartResponse>(
            ServiceMapping::Enhanced,
            &Name::parse("/lore/start_teach").unwrap(),
            &ServiceTypeName::new("lore_msgs", "StartTeach"),
            reliable(),
            reliable(),
        )
        .unwrap();
    let end = participant
        .node
        .create_client::<EndSessionRequest, EndSessionResponse>(
            ServiceMapping::Enhanced,
            &Name::parse("/lore/end_teach").unwrap(),
            &ServiceTypeName::new("lore_msgs", "EndSession"),
            reliable(),
            reliable(),
        )
        .unwrap();

    let apple = views(&data, "apple", 2)[0].clone();
    let bowls = views(&data, "bowl", 1);
    let first = Scene::compose(&[("a", &apple), ("bowl", &bowls[0])]);
    // The node answers, so it has seen the boxes the tutor points at.
    camera.answer(&first, &mut node);

    // "This is a bowl": the service may not be matched yet at the first request, so it is asked again.
    let request = StartTeachRequest {
        category: "bowl".into(),
        instance: String::new(),
        detection_id: "bowl".into(),
        box_index: 0,
        auto_commit: true,
    };
    let mut asked = Instant::now() - Duration::from_secs(10);
    let response = wait_for(
        Duration::from_secs(30),
        || start.receive_response().ok().flatten().map(|(_, r)| r),
        || {
            if asked.elapsed() > Duration::from_secs(2) {
                asked = Instant::now();
                let _ = start.send_request(request.clone());
            }
        },
    )
    .unwrap_or_else(|| panic!("start_teach never answered:\n{}", node.log_text()));
    assert!(response.accepted, "{response:?}");
    assert_eq!(response.detection_id, "bowl");

    // Successive views of the bowl, one a frame, until the session has enough and commits.
    let mut committed = None;
    let mut statuses = 0;
    'views: for view in bowls.iter().skip(1) {
        let scene = Scene::compose(&[("a", &apple), ("bowl", view)]);
        camera.publish(&scene);
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some((s, _))) = status.take() {
                statuses += 1;
                assert_eq!(s.session_id, response.session_id);
                if s.committed {
                    committed = Some(s);
                    break 'views;
                }
                continue 'views;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        node.assert_running();
    }
    let stored = match committed {
        Some(s) => s.stored,
        None => {
            // Every view was offered without the session stopping: the tutor commits by hand.
            let _ = end.send_request(EndSessionRequest { commit: true });
            let r = wait_for(
                Duration::from_secs(20),
                || end.receive_response().ok().flatten().map(|(_, r)| r),
                || {},
            )
            .expect("end_teach answers");
            assert!(r.ok, "{r:?}");
            u32::MAX
        }
    };
    assert!(statuses >= 2, "a status per offered view: {statuses}");
    assert!(stored >= 1, "views learned: {stored}");

    // A view from another camera height is now a bowl.
    let unseen = views(&data, "bowl", 2)[10].clone();
    let scene = Scene::compose(&[("a", &apple), ("bowl", &unseen)]);
    let answer = camera.answer(&scene, &mut node);
    assert_eq!(top_class(&answer, "bowl"), "bowl", "{answer:?}");
    assert_eq!(top_class(&answer, "a"), "apple", "{answer:?}");
}

#[test]
fn an_observation_session_fuses_views_of_one_box() {
    let Some(data) = washington() else { return };
    let _one = exclusive();
    let server = Server::start();
    server.teach("apple", &every(&views(&data, "apple", 1), 2, 12));
    server.teach("ball", &every(&views(&data, "ball", 1), 4, 12));
    server.settle();
    let domain = random_domain();
    let mut node = NodeProcess::start(&server.grpc_url(), domain, &[]);
    let mut participant = Participant::new(domain);
    let mut camera = Camera::new(&mut participant);
    let belief_topic = participant.topic("/lore/observation", "lore_msgs", "ObservationBelief");
    let beliefs: Subscription<ObservationBelief> = participant
        .node
        .create_subscription(&belief_topic, None)
        .unwrap();
    let start = participant
        .node
        .create_client::<StartObservationRequest, StartResponse>(
            ServiceMapping::Enhanced,
            &Name::parse("/lore/start_observation").unwrap(),
            &ServiceTypeName::new("lore_msgs", "StartObservation"),
            reliable(),
            reliable(),
        )
        .unwrap();

    let apples = views(&data, "apple", 2);
    let ball = views(&data, "ball", 2)[0].clone();
    camera.answer(
        &Scene::compose(&[("x", &ball), ("y", &apples[0])]),
        &mut node,
    );
    // The box at index 1 (the apple), by index since the request names no id.
    let request = StartObservationRequest {
        detection_id: String::new(),
        box_index: 1,
    };
    let mut asked = Instant::now() - Duration::from_secs(10);
    let response = wait_for(
        Duration::from_secs(30),
        || start.receive_response().ok().flatten().map(|(_, r)| r),
        || {
            if asked.elapsed() > Duration::from_secs(2) {
                asked = Instant::now();
                let _ = start.send_request(request.clone());
            }
        },
    )
    .unwrap_or_else(|| panic!("start_observation never answered:\n{}", node.log_text()));
    assert!(response.accepted, "{response:?}");
    assert_eq!(response.detection_id, "y");

    let mut last = None;
    'views: for view in apples.iter().skip(1) {
        camera.publish(&Scene::compose(&[("x", &ball), ("y", view)]));
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some((b, _))) = beliefs.take() {
                assert_eq!(b.session_id, response.session_id);
                let done = b.done;
                last = Some(b);
                if done {
                    break 'views;
                }
                continue 'views;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        node.assert_running();
    }
    let last = last.unwrap_or_else(|| panic!("no belief published:\n{}", node.log_text()));
    assert!(last.done, "the session stops within the views: {last:?}");
    assert!(last.views >= 1, "{last:?}");
    assert_eq!(last.category, "apple", "{last:?}");
    assert_eq!(last.detection_id, "y");
}
