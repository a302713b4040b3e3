//! Who is connected to the servers a command started, for its status line: the established
//! TCP connections whose local end is one of their ports, as the kernel lists them
//! (`/proc/net/tcp`, `/proc/net/tcp6`; the same table `ss -tn` reads). Every protocol counts
//! alike this way (Zenoh sessions, INDI and LX200 clients, browsers, Alpaca's keep-alive
//! connections) without each server keeping a count of its own.

use std::collections::BTreeMap;

/// The kernel's state number for an established connection.
const ESTABLISHED: &str = "01";

/// Established connections per local port in `ports`, from the text of a `/proc/net/tcp*`
/// table. Lines that do not parse are skipped (the header, a format this does not know).
pub fn established(table: &str, ports: &[u16]) -> BTreeMap<u16, usize> {
    let mut out = BTreeMap::new();
    for line in table.lines() {
        let mut fields = line.split_whitespace();
        let (Some(_slot), Some(local), Some(_remote), Some(state)) =
            (fields.next(), fields.next(), fields.next(), fields.next())
        else {
            continue;
        };
        if state != ESTABLISHED {
            continue;
        }
        let Some(port) = local
            .rsplit_once(':')
            .and_then(|(_, p)| u16::from_str_radix(p, 16).ok())
        else {
            continue;
        };
        if ports.contains(&port) {
            *out.entry(port).or_insert(0) += 1;
        }
    }
    out
}

/// The established connections to `ports` on this host now; `None` where the kernel's tables
/// cannot be read (not Linux).
pub fn connected(ports: &[u16]) -> Option<BTreeMap<u16, usize>> {
    let mut total: BTreeMap<u16, usize> = BTreeMap::new();
    let mut read_any = false;
    for table in ["/proc/net/tcp", "/proc/net/tcp6"] {
        if let Ok(text) = std::fs::read_to_string(table) {
            read_any = true;
            for (p, n) in established(&text, ports) {
                *total.entry(p).or_insert(0) += n;
            }
        }
    }
    read_any.then_some(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn established_connections_are_counted_by_local_port() {
        // Two clients on 7447 (0x1D17), one on 8080 (0x1F90), the listener itself (state 0A),
        // our own outgoing connection to 7447 (remote port, not local), and a closing one.
        let table = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0100007F:1D17 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 1 1
   1: 0100007F:1D17 0100007F:A1B2 01 00000000:00000000 00:00000000 00000000     0        0 2 1
   2: 0100007F:1D17 0100007F:A1B3 01 00000000:00000000 00:00000000 00000000     0        0 3 1
   3: 0100007F:A1B2 0100007F:1D17 01 00000000:00000000 00:00000000 00000000     0        0 4 1
   4: 0100007F:1F90 0100007F:C000 01 00000000:00000000 00:00000000 00000000     0        0 5 1
   5: 0100007F:1F90 0100007F:C001 06 00000000:00000000 00:00000000 00000000     0        0 6 1
garbage line
";
        let n = established(table, &[7447, 8080, 9999]);
        assert_eq!(n.get(&7447), Some(&2));
        assert_eq!(n.get(&8080), Some(&1));
        assert_eq!(n.get(&9999), None);
        // IPv6 rows have the same shape with longer addresses.
        let v6 = "   0: 00000000000000000000000001000000:1D17 00000000000000000000000001000000:D431 01 0 0 0 0 0 0";
        assert_eq!(established(v6, &[7447]).get(&7447), Some(&1));
    }
}
