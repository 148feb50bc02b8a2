//! Network namespaces for the chaos test (root only): each worker in a namespace of its own,
//! joined to the test's namespace by a veth pair, so that a link can be set down (a partition
//! below TCP: nothing passes, and no connection learns of it) and up again.
//!
//! The addresses are IPv4 link-local (169.254.0.0/16), on these links only: the master listens
//! on [`MASTER_IP`], an address of the test's loopback device, which each namespace reaches
//! through its link (its default route); worker `k` is 169.254.k.2 and its link's far end
//! 169.254.k.1. Nothing is routed off the machine.

use std::process::Command;

/// Where the master listens, reachable from every namespace.
pub const MASTER_IP: &str = "169.254.0.1";

/// One worker's namespace and link.
#[derive(Debug, Clone)]
pub struct NsLink {
    /// The namespace's name (`ip netns exec NAME …`).
    pub namespace: String,
    /// The link's device in the test's namespace: setting it down cuts the worker off.
    pub device: String,
    /// The worker's address inside its namespace.
    pub inside: String,
}

/// The namespaces and links made so far; all are deleted on drop.
pub struct Network {
    links: Vec<NsLink>,
}

/// Runs `ip ARGS`; an error names the command and what it said.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Network {
    /// Gives the test's loopback device [`MASTER_IP`]; fails (naming why) where network
    /// namespaces cannot be made, e.g. without root.
    pub fn new() -> Result<Network, String> {
        match ip(&["addr", "add", &format!("{MASTER_IP}/32"), "dev", "lo"]) {
            Err(e) if !e.contains("File exists") => return Err(e),
            _ => {}
        }
        Ok(Network { links: Vec::new() })
    }

    /// A new namespace with its link, up.
    pub fn add(&mut self) -> Result<NsLink, String> {
        let k = self.links.len() + 1;
        assert!(k < 250, "too many namespaces");
        let namespace = format!("modbots-chaos-{k}");
        let device = format!("mbchaos{k}");
        // Leftovers of a run that was killed before it cleaned up.
        let _ = ip(&["link", "del", &device]);
        let _ = ip(&["netns", "del", &namespace]);
        let near = format!("169.254.{k}.1");
        let inside = format!("169.254.{k}.2");
        ip(&["netns", "add", &namespace])?;
        ip(&[
            "link", "add", &device, "type", "veth", "peer", "name", "eth0", "netns", &namespace,
        ])?;
        ip(&["addr", "add", &format!("{near}/30"), "dev", &device])?;
        ip(&["link", "set", &device, "up"])?;
        ip(&["-n", &namespace, "link", "set", "lo", "up"])?;
        ip(&[
            "-n",
            &namespace,
            "addr",
            "add",
            &format!("{inside}/30"),
            "dev",
            "eth0",
        ])?;
        ip(&["-n", &namespace, "link", "set", "eth0", "up"])?;
        ip(&["-n", &namespace, "route", "add", "default", "via", &near])?;
        let link = NsLink {
            namespace,
            device,
            inside,
        };
        self.links.push(link.clone());
        Ok(link)
    }

    /// Sets a link down (a partition) or up again.
    pub fn set(&self, link: &NsLink, up: bool) {
        ip(&["link", "set", &link.device, if up { "up" } else { "down" }])
            .unwrap_or_else(|e| panic!("{e}"));
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for link in &self.links {
            // Deleting one end of a veth pair deletes both.
            let _ = ip(&["link", "del", &link.device]);
            let _ = ip(&["netns", "del", &link.namespace]);
        }
        let _ = ip(&["addr", "del", &format!("{MASTER_IP}/32"), "dev", "lo"]);
    }
}
