//! The live robot link over ROS 2 (DDS, through `ros2-client` on RustDDS: no ROS installation).
//! `config` is `robot.toml`; `msgs` the ROS message types as serde structs; `link` the
//! per-topic statistics (rate, age, drops, the latest problem); `source` the [`Ros2Source`]
//! (sensors in, commands out) behind the pipeline's `Source` trait.

pub mod config;
pub mod convert;
pub mod link;
pub mod msgs;
pub mod source;

pub use config::RobotConfig;
pub use source::Ros2Source;

use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::ros2::QosPolicies;
use ros2_client::{Context, ContextOptions, Name, Node, NodeName, NodeOptions, QosProfile};

use link::Role;

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// `ROS_DOMAIN_ID` is set to something that is not a domain.
    #[error("ROS_DOMAIN_ID={0:?} is not a domain id (0 to 232)")]
    DomainId(String),
    /// DDS refused something (a participant, topic, reader or writer).
    #[error("ROS 2: {what}: {reason}")]
    Dds {
        /// What was being created.
        what: String,
        /// The middleware's reason.
        reason: String,
    },
    /// The datum is not a position.
    #[error("the datum: {0}")]
    Datum(String),
    /// No usable fix came within the start-up time, so there is no datum.
    #[error(
        "no usable GNSS fix on {topic} within {timeout_s} s ({why}); give robot.toml a [datum] \
         or check the topic"
    )]
    NoDatum {
        /// The GNSS topic.
        topic: String,
        /// How long it waited.
        timeout_s: f64,
        /// The last problem seen on the topic.
        why: String,
    },
}

/// The DDS domain: `ROS_DOMAIN_ID` when it is set, else 0 (as every ROS 2 node does).
pub fn domain_id() -> Result<u16, LinkError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => s
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or(LinkError::DomainId(s)),
    }
}

/// A DDS participant on the environment's domain with one node named `name`.
pub fn open_node(name: &str) -> Result<(Context, Node), LinkError> {
    open_node_on(name, domain_id()?)
}

/// A DDS participant on `domain` with one node named `name`.
pub fn open_node_on(name: &str, domain: u16) -> Result<(Context, Node), LinkError> {
    let dds = |what: &str, reason: String| LinkError::Dds {
        what: what.to_owned(),
        reason,
    };
    let ctx = Context::with_options(ContextOptions::new().domain_id(domain))
        .map_err(|e| dds(&format!("joining DDS domain {domain}"), format!("{e:?}")))?;
    let node_name = NodeName::new("/", name)
        .map_err(|e| dds(&format!("node name {name}"), format!("{e:?}")))?;
    let node = ctx
        .new_node(node_name, NodeOptions::new().enable_rosout(false))
        .map_err(|e| dds(&format!("creating node {name}"), format!("{e:?}")))?;
    Ok((ctx, node))
}

/// Sensor data as ROS 2 drivers publish it (`rclcpp::SensorDataQoS`): best effort, keep last.
pub const fn sensor_qos(depth: usize) -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth })
}

/// Commands: reliable, keep last 10 (the ROS 2 default profile). A full send window fails at
/// once rather than stalling the control loop.
pub const fn command_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Fail,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// `/tf_static`: reliable and transient local, so a late subscriber gets the transforms.
pub const fn tf_static_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Fail,
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 100 })
}

/// The QoS this node asks for (a sensor or `/tf_static`) or offers (the command) on a topic.
fn our_qos(role: Role) -> QosPolicies {
    match role {
        Role::Command => command_qos().into(),
        Role::TfStatic => tf_static_qos().into(),
        _ => sensor_qos(1).into(),
    }
}

/// Why a remote end on this topic and this node cannot be matched, by DDS's own rule
/// (request-versus-offer), naming the policy; `None` when every end matches.
pub(crate) fn qos_mismatch(role: Role, ends: &[&(String, String, QosPolicies)]) -> Option<String> {
    let ours = our_qos(role);
    ends.iter().find_map(|(_, _, theirs)| {
        let (offered, requested) = if role == Role::Command {
            (&ours, theirs)
        } else {
            (theirs, &ours)
        };
        offered.compliance_failure_wrt(requested).map(|policy| {
            let side = if role == Role::Command {
                "a subscriber asks for"
            } else {
                "a publisher offers"
            };
            format!(
                "QoS mismatch on {policy:?}: {side} {}, and this node {} {}, so nothing \
                 passes between them",
                describe_qos(theirs),
                if role == Role::Command {
                    "offers"
                } else {
                    "asks for"
                },
                describe_qos(&ours)
            )
        })
    })
}

/// Reliability and durability in the words ROS 2 tools use.
fn describe_qos(q: &QosPolicies) -> String {
    let reliability = match q.reliability() {
        Some(ros2_client::ros2::policy::Reliability::Reliable { .. }) => "reliable",
        Some(ros2_client::ros2::policy::Reliability::BestEffort) => "best effort",
        None => "default reliability",
    };
    let durability = match q.durability() {
        Some(ros2_client::ros2::policy::Durability::TransientLocal) => "transient local",
        Some(ros2_client::ros2::policy::Durability::Volatile) => "volatile",
        Some(other) => return format!("{reliability}, {other:?}"),
        None => "default durability",
    };
    format!("{reliability}, {durability}")
}

/// A topic of message type `M` on `node`, with `qos` for the topic and the end.
fn topic_of<M: msgs::RosType>(
    node: &mut Node,
    topic: &str,
    qos: &QosProfile,
) -> Result<ros2_client::dds::rustdds::Topic, LinkError> {
    node.create_topic(&topic_name(topic)?, M::type_name(), qos)
        .map_err(|e| LinkError::Dds {
            what: format!("topic {topic}"),
            reason: format!("{e:?}"),
        })
}

/// A writer of `M` on `topic` (a ROS name) with `qos`.
pub fn publisher<M: msgs::RosType>(
    node: &mut Node,
    topic: &str,
    qos: QosProfile,
) -> Result<ros2_client::Publisher<M>, LinkError> {
    let t = topic_of::<M>(node, topic, &qos)?;
    node.create_publisher(&t, Some(qos))
        .map_err(|e| LinkError::Dds {
            what: format!("publishing on {topic}"),
            reason: format!("{e:?}"),
        })
}

/// A reader of `M` on `topic` (a ROS name) with `qos`.
pub fn subscription<M: msgs::RosType>(
    node: &mut Node,
    topic: &str,
    qos: QosProfile,
) -> Result<ros2_client::Subscription<M>, LinkError> {
    let t = topic_of::<M>(node, topic, &qos)?;
    node.create_subscription(&t, Some(qos))
        .map_err(|e| LinkError::Dds {
            what: format!("subscribing to {topic}"),
            reason: format!("{e:?}"),
        })
}

/// A ROS topic name as ros2-client takes it (the config has checked the syntax).
pub fn topic_name(name: &str) -> Result<Name, LinkError> {
    Name::parse(name).map_err(|e| LinkError::Dds {
        what: format!("topic name {name}"),
        reason: format!("{e:?}"),
    })
}
