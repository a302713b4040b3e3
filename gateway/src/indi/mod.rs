//! The INDI server (KStars/Ekos, PHD2 on Linux): INDI's XML protocol spoken directly, one
//! device, "Torus Mount", with the standard telescope properties. This is its first part:
//! [`xml`], the element stream and the writer's escaping.

pub mod xml;
