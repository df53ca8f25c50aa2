//! The Zenoh keys of a run, `himaq/<run id>/<service>`, as the iceoryx2
//! services are named on each host.

/// Every key one run's bridges use.
#[derive(Debug, Clone)]
pub struct Keys {
    pub run_id: String,
    /// Actor hosts -> learner host: transitions (reliable, blocking).
    pub transitions: String,
    /// Every run's transitions, so that one naming another run is counted.
    pub any_run_transitions: String,
    /// Actor hosts -> learner host: episode summaries.
    pub episodes: String,
    /// Actor hosts -> learner host: heartbeats.
    pub health: String,
    /// Learner host -> actor hosts: weights (latest wins).
    pub weights: String,
    /// Queryable on the learner host: the newest weights, for a host that
    /// (re)joins between broadcasts.
    pub latest_weights: String,
    /// Learner host -> actor hosts: control commands.
    pub control: String,
    /// Queryable on the learner host: join requests.
    pub join: String,
    /// The learner host's liveliness token: gone when its bridge is.
    pub learner_alive: String,
    /// Learner host -> actor hosts: the run is over.
    pub ended: String,
}

impl Keys {
    /// The keys of `run_id`; refuses a run id that is not one key chunk.
    pub fn new(run_id: &str) -> Result<Self, crate::BridgeError> {
        let valid = !run_id.is_empty()
            && run_id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if !valid {
            return Err(crate::BridgeError::Config(format!(
                "run id `{run_id}` is not a run id (letters, digits, '-' and '_')"
            )));
        }
        let key = |service: &str| format!("himaq/{run_id}/{service}");
        Ok(Self {
            run_id: run_id.to_string(),
            transitions: key("transitions"),
            any_run_transitions: "himaq/*/transitions".into(),
            episodes: key("episodes"),
            health: key("health"),
            weights: key("weights"),
            latest_weights: key("weights/latest"),
            control: key("control"),
            join: key("join"),
            learner_alive: key("learner"),
            ended: key("ended"),
        })
    }

    /// The run id a transitions key names, if it is one.
    pub fn run_of(key: &str) -> Option<&str> {
        key.strip_prefix("himaq/")?.strip_suffix("/transitions")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_namespaced_and_run_ids_checked() {
        let keys = Keys::new("ab12").unwrap();
        assert_eq!(keys.transitions, "himaq/ab12/transitions");
        assert_eq!(Keys::run_of(&keys.transitions), Some("ab12"));
        assert_eq!(Keys::run_of("himaq/ab12/episodes"), None);
        for bad in ["", "a/b", "a*", "a b", "**"] {
            assert!(Keys::new(bad).is_err(), "{bad}");
        }
    }
}
