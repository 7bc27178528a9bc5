//! The small `[x, z]` vector helpers of the floor plane that driving ([`super::motion`]),
//! navigation ([`super::nav`]) and actions share: sums, differences, lengths, the right of a
//! heading, a location's floor point.

pub(super) fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

pub(super) fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

pub(super) fn scale(a: [f64; 2], k: f64) -> [f64; 2] {
    [a[0] * k, a[1] * k]
}

pub(super) fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

pub(super) fn norm(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

pub(super) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    norm(sub(a, b))
}

/// `a` rotated by -90 degrees in the `[x, z]` plane: "right" of a heading, by capmesh's
/// convention.
pub(super) fn right_of(a: [f64; 2]) -> [f64; 2] {
    [a[1], -a[0]]
}

pub(super) fn xz(location: [f64; 3]) -> [f64; 2] {
    [location[0], location[2]]
}
