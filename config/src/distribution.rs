//! `[distribution]`: which host of a rig runs which stages, and where the hosts reach each
//! other. Without the section the whole rig runs in one process with no network at all.

use serde::Deserialize;
use std::net::SocketAddr;

/// `[distribution]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistributionSpec {
    /// The rig's name on the network: hosts of one rig see only each other's keys.
    #[serde(default = "default_rig_name")]
    pub rig: String,
    /// A host silent this long is gone, milliseconds (keep-alives go at a quarter of it).
    #[serde(default = "default_lease_ms")]
    pub lease_ms: u64,
    /// Large frames between hosts on one machine go through shared memory (false: always
    /// through the socket, as between machines).
    #[serde(default = "yes")]
    pub shared_memory: bool,
    /// `[[distribution.hosts]]`, two or more.
    #[serde(default)]
    pub hosts: Vec<HostSpec>,
}

fn yes() -> bool {
    true
}

fn default_rig_name() -> String {
    "holorig".into()
}

fn default_lease_ms() -> u64 {
    1000
}

/// `[[distribution.hosts]]`: one host of the rig.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSpec {
    /// Its name, as `holorig run --host NAME` gives it.
    pub name: String,
    /// Runs the cameras and the fusion (exactly one host does); it also serves the control
    /// endpoint and the viewer feeds, and tells the other hosts where the viewers are.
    #[serde(default)]
    pub fusion: bool,
    /// Where the other hosts reach it: `tcp/HOST:PORT`.
    pub endpoint: String,
    /// Where it listens (default: `endpoint`), e.g. `tcp/0.0.0.0:7447`.
    #[serde(default)]
    pub listen: Option<String>,
    /// The viewer slots (indices into `[[slms]]`) whose holograms it computes and shows;
    /// slots no host names are the fusion host's.
    #[serde(default)]
    pub viewers: Vec<usize>,
    /// Its metrics endpoint (default: `metrics.listen`).
    #[serde(default)]
    pub metrics_listen: Option<SocketAddr>,
}

impl DistributionSpec {
    /// The host named `name`.
    pub fn host(&self, name: &str) -> Option<&HostSpec> {
        self.hosts.iter().find(|h| h.name == name)
    }

    /// The host that runs the cameras and the fusion (validation makes it exist).
    pub fn fusion_host(&self) -> Option<&HostSpec> {
        self.hosts.iter().find(|h| h.fusion)
    }

    /// The host that computes viewer slot `k`: the one naming it, else the fusion host.
    pub fn host_of_slot(&self, k: usize) -> Option<&HostSpec> {
        self.hosts
            .iter()
            .find(|h| h.viewers.contains(&k))
            .or_else(|| self.fusion_host())
    }

    /// The host slot `k`'s SLM hangs off: `slm_host` (its `[[slms]] host`), else the host that
    /// computes the slot.
    pub fn slm_host<'a>(&'a self, k: usize, slm_host: Option<&'a str>) -> Option<&'a str> {
        slm_host.or_else(|| self.host_of_slot(k).map(|h| h.name.as_str()))
    }

    /// The hosts' names, for messages.
    pub fn names(&self) -> Vec<&str> {
        self.hosts.iter().map(|h| h.name.as_str()).collect()
    }
}

impl HostSpec {
    /// Where it listens.
    pub fn listen_endpoint(&self) -> &str {
        self.listen.as_deref().unwrap_or(&self.endpoint)
    }
}

/// A name that can be part of a network key: letters, digits, `-` and `_`.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// `tcp/HOST:PORT` with a port (an IP address or a host name); the error says what is wrong.
pub fn check_endpoint(e: &str) -> Result<(), String> {
    let Some(addr) = e.strip_prefix("tcp/") else {
        return Err(format!("{e:?}: the form is \"tcp/HOST:PORT\""));
    };
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(format!("{e:?}: no port (the form is \"tcp/HOST:PORT\")"));
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || host.contains('/') {
        return Err(format!("{e:?}: no host (the form is \"tcp/HOST:PORT\")"));
    }
    match port.parse::<u16>() {
        Ok(_) => Ok(()),
        Err(_) => Err(format!("{e:?}: port {port:?} is not 0 to 65535")),
    }
}

/// Every rule of the section: `(key, message)` for each broken one, for `slots` viewer slots.
pub(crate) fn check(d: &DistributionSpec, slots: usize) -> Vec<(String, String)> {
    let mut errors = Vec::new();
    let mut err = |key: String, message: String| errors.push((key, message));
    if !valid_name(&d.rig) {
        err(
            "distribution.rig".into(),
            format!("{:?}: letters, digits, '-' and '_' only (up to 64)", d.rig),
        );
    }
    if !(100..=60_000).contains(&d.lease_ms) {
        err(
            "distribution.lease_ms".into(),
            format!("{} ms: must be 100 to 60000", d.lease_ms),
        );
    }
    if d.hosts.len() < 2 {
        err(
            "distribution".into(),
            format!(
                "{} [[distribution.hosts]]: a split rig has two or more hosts (without the section everything runs in one process)",
                d.hosts.len()
            ),
        );
    }
    let fusion: Vec<usize> = (0..d.hosts.len()).filter(|&i| d.hosts[i].fusion).collect();
    if fusion.len() != 1 && !d.hosts.is_empty() {
        let key = match fusion.get(1) {
            Some(i) => format!("distribution.hosts[{i}].fusion"),
            None => "distribution.hosts".into(),
        };
        err(
            key,
            format!(
                "{} hosts have fusion = true: exactly one host runs the cameras and the fusion",
                fusion.len()
            ),
        );
    }
    let mut owner: Vec<Option<usize>> = vec![None; slots];
    for (i, h) in d.hosts.iter().enumerate() {
        let key = |k: &str| format!("distribution.hosts[{i}].{k}");
        if !valid_name(&h.name) {
            err(
                key("name"),
                format!("{:?}: letters, digits, '-' and '_' only (up to 64)", h.name),
            );
        }
        if let Some(j) = d.hosts[..i].iter().position(|o| o.name == h.name) {
            err(
                key("name"),
                format!("{:?}: also the name of hosts[{j}]", h.name),
            );
        }
        if let Err(e) = check_endpoint(&h.endpoint) {
            err(key("endpoint"), e);
        }
        if let Some(l) = &h.listen
            && let Err(e) = check_endpoint(l)
        {
            err(key("listen"), e);
        }
        if let Some(j) = d.hosts[..i].iter().position(|o| o.endpoint == h.endpoint) {
            err(
                key("endpoint"),
                format!("{:?}: also hosts[{j}]'s endpoint", h.endpoint),
            );
        }
        for &k in &h.viewers {
            match owner.get_mut(k) {
                None => err(
                    key("viewers"),
                    format!(
                        "viewer slot {k}: the rig has {slots} slots (one per [[slms]] entry, 0 to {})",
                        slots.saturating_sub(1)
                    ),
                ),
                Some(Some(j)) => err(
                    key("viewers"),
                    format!(
                        "viewer slot {k}: hosts[{j}] ({:?}) computes it already",
                        d.hosts[*j].name
                    ),
                ),
                Some(o) => *o = Some(i),
            }
        }
    }
    errors
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_need_tcp_a_host_and_a_port() {
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("tcp/cgh-a.lab:7447").is_ok());
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        for bad in [
            "udp/1.2.3.4:5",
            "tcp/1.2.3.4",
            "tcp/:7447",
            "tcp/h:99999",
            "7447",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
    }
}
