//! Network namespaces for the chaos test (root only): the master in a namespace of its own and
//! each worker in one of its own, every worker's namespace joined to the master's by a veth
//! pair, so that a link can be set down (a partition below TCP: nothing passes, and no
//! connection learns of it) and up again.
//!
//! The addresses are IPv4 link-local (169.254.0.0/16), on these links only:
//! - the test's namespace and the master's are joined by one more pair, [`PROXY_IP`] on the
//!   test's side (where its fault-injecting proxies listen) and [`MASTER_IP`] on the master's;
//! - worker `k`'s link is 169.254.k.1 on the master's side and 169.254.k.2 on the worker's.
//!
//! The master's namespace forwards between its links (a sysctl of that namespace only), so the
//! proxies reach the workers through it and the workers reach the proxies. Nothing is routed
//! off the machine.

use std::process::Command;

/// The master's address in its namespace, which the test and every worker reach.
pub const MASTER_IP: &str = "169.254.0.1";
/// The test's address on its link to the master's namespace: proxies listen here.
pub const PROXY_IP: &str = "169.254.0.2";
/// The master's namespace.
pub const MASTER_NAMESPACE: &str = "modbots-chaos-m";
/// The test's end of its link to the master's namespace.
const TEST_DEVICE: &str = "mbchaosm";

/// One worker's namespace and link.
#[derive(Debug, Clone)]
pub struct NsLink {
    /// The namespace's name (`ip netns exec NAME …`).
    pub namespace: String,
    /// The link's device in the master's namespace: setting it down cuts the worker off.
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

/// Deletes what an earlier run that was killed before it cleaned up may have left.
fn clear() {
    let _ = ip(&["link", "del", TEST_DEVICE]);
    let _ = ip(&["netns", "del", MASTER_NAMESPACE]);
    for k in 1..250 {
        let ns = format!("modbots-chaos-{k}");
        if std::path::Path::new("/run/netns").join(&ns).exists() {
            let _ = ip(&["netns", "del", &ns]);
        }
    }
}

impl Network {
    /// The master's namespace and its link to the test's; fails (naming why) where network
    /// namespaces cannot be made, e.g. without root.
    pub fn new() -> Result<Network, String> {
        clear();
        let m = MASTER_NAMESPACE;
        ip(&["netns", "add", m])?;
        let network = Network { links: Vec::new() };
        ip(&[
            "link",
            "add",
            TEST_DEVICE,
            "type",
            "veth",
            "peer",
            "name",
            "eth0",
            "netns",
            m,
        ])?;
        ip(&["addr", "add", &format!("{PROXY_IP}/30"), "dev", TEST_DEVICE])?;
        ip(&["link", "set", TEST_DEVICE, "up"])?;
        ip(&["-n", m, "link", "set", "lo", "up"])?;
        ip(&[
            "-n",
            m,
            "addr",
            "add",
            &format!("{MASTER_IP}/30"),
            "dev",
            "eth0",
        ])?;
        ip(&["-n", m, "link", "set", "eth0", "up"])?;
        let out = Command::new("ip")
            .args(["netns", "exec", m, "sysctl", "-qw", "net.ipv4.ip_forward=1"])
            .output()
            .map_err(|e| format!("cannot run sysctl: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "sysctl net.ipv4.ip_forward=1 in {m}: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(network)
    }

    /// A new worker namespace with its link to the master's, up.
    pub fn add(&mut self) -> Result<NsLink, String> {
        let k = self.links.len() + 1;
        assert!(k < 250, "too many namespaces");
        let m = MASTER_NAMESPACE;
        let namespace = format!("modbots-chaos-{k}");
        let device = format!("w{k}");
        let near = format!("169.254.{k}.1");
        let inside = format!("169.254.{k}.2");
        ip(&["netns", "add", &namespace])?;
        ip(&[
            "-n", m, "link", "add", &device, "type", "veth", "peer", "name", "eth0", "netns",
            &namespace,
        ])?;
        ip(&[
            "-n",
            m,
            "addr",
            "add",
            &format!("{near}/30"),
            "dev",
            &device,
        ])?;
        ip(&["-n", m, "link", "set", &device, "up"])?;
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
        // The test's proxies reach the worker through the master's namespace.
        ip(&[
            "route",
            "add",
            &format!("169.254.{k}.0/30"),
            "via",
            MASTER_IP,
        ])?;
        let link = NsLink {
            namespace,
            device,
            inside,
        };
        self.links.push(link.clone());
        Ok(link)
    }

    /// Sets a worker's link down (a partition) or up again.
    pub fn set(&self, link: &NsLink, up: bool) {
        ip(&[
            "-n",
            MASTER_NAMESPACE,
            "link",
            "set",
            &link.device,
            if up { "up" } else { "down" },
        ])
        .unwrap_or_else(|e| panic!("{e}"));
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        // A namespace's devices go with it, and a veth pair with either end (routes too).
        for link in &self.links {
            let _ = ip(&["netns", "del", &link.namespace]);
        }
        let _ = ip(&["link", "del", TEST_DEVICE]);
        let _ = ip(&["netns", "del", MASTER_NAMESPACE]);
    }
}
