//! Every key expression capmesh uses, built in one place: `capmesh/<fleet>/...`.
//!
//! | key expression | kind | carries |
//! |---|---|---|
//! | `capmesh/<fleet>/scope/<scope>/favor/<id>/<from>` | queryable of robot `<id>` on its own scope (`.../scope/<own>/favor/<id>/*`); robot `<from>` asks as `.../favor/*/<from>` on each scope of its neighbourhood | favor and capability requests (Phase 1 rounds); the answer comes back on `.../favor/<id>/<from>` |
//! | `capmesh/<fleet>/robot/<id>/offer/*` | robot `<id>`'s one queryable for what is addressed to it (`.../robot/<id>/*/*`, [`Keys::addressed`]), kind chunk `offer` | job offers from operators (`capmesh inject`, `capmesh sim`) |
//! | `capmesh/<fleet>/robot/<id>/rpc/<from>` | the same queryable (`.../robot/<id>/*/*`), kind chunk `rpc`; robot `<from>` asks on its own chunk | what robots say to each other: acceptances, renewals, releases, leaves, steps, a subcontract handed over; a dispatcher's hello (`<from>` its name), answered with the robot's status |
//! | `capmesh/<fleet>/robot/<id>/telemetry` | robot `<id>`'s one declared publisher (sent only when someone subscribes) | its status (state, LED, pose, battery) and its events (favor traffic, actions, for the viewer) |
//! | `capmesh/<fleet>/robot/<id>/decision` | put of robot `<id>` (no declared publisher: an operator always waits for it) | each Phase 1 outcome it reached as an agent |
//! | `capmesh/<fleet>/alive/<id>` | liveliness token of robot `<id>` | presence |
//! | `capmesh/<fleet>/robot/<id>/act` | queryable of robot `<id>`'s body (physics stub or driver) | actions, answered with their outcome |
//! | `capmesh/<fleet>/robot/<id>/body/<from>` | the robot's addressed queryable, kind chunk `body`; the physics stub asks as `world`, a driver as the robot | its body's pose, battery, tower, what it holds |
//! | `capmesh/<fleet>/world/snapshot` | publication and queryable of the physics stub | the world, for observers |
//! | `capmesh/<fleet>/world/site` | queryable of the physics stub (`capmesh world`) | job sites laid out and cleared |
//! | `capmesh/<fleet>/robot/<agent>/odkg` | publication of the team's agent | the ODKG updates of `<agent>`'s team |
//! | `capmesh/<fleet>/dispatch/<dispatcher>/<kind>/<from>` | queryable of dispatcher `<dispatcher>` (`.../dispatch/<dispatcher>/*/*`, [`Keys::dispatcher`]); operator `<from>` asks on its own chunk, kind `submit`, `jobs` (list, show) or `cancel` | operators' requests to the dispatcher (`capmesh submit`, `capmesh jobs`), answered with the job(s); the dispatcher offers jobs on the robots' `offer` keys as any operator does, and asks their status with a hello on `robot/*/rpc/<dispatcher>` |
//!
//! *Scopes* are how a favor request reaches only the agent's neighbourhood: a robot answers
//! requests on one scope, its own, and an agent asks on every scope of its neighbourhood
//! (one `get` per scope, at once, the answers merged). In a simulation the scopes are cells
//! of a grid as wide as the communication range: a robot listens on its own cell and asks
//! the 3 x 3 cells around it ([`neighbourhood`]), so every robot within range hears the agent
//! (a robot answers an agent exactly when their cells are equal or adjacent; the router
//! routes each query to the queryables of that cell and no others). Zenoh's key expressions
//! cannot name three consecutive cells in one chunk, hence one `get` per cell. On a real
//! network the scope is configured (`"lab"`, say: asked and listened on), and whoever
//! listens on it is a neighbour.
//!
//! So a robot declares one favor queryable, whatever its neighbourhood, one queryable for
//! everything addressed to it ([`Keys::addressed`]: the kind chunk, `offer`, `rpc` or
//! `body`, says which; nothing else is asked on `robot/<id>/*/*`), one publisher for its
//! telemetry and its liveliness token; its decisions are plain puts, which declare nothing.
//!
//! Every key a robot serves or publishes on names the robot, and job offers have a key of
//! their own: so a fleet's access control can say per robot what it may say (robot X only on
//! X's keys, favors answered only as X, job offers only from operators;
//! `capmesh_mesh::secure`). A request from one robot to another names its sender too, as the
//! key's last chunk (`<from>`): the rules let robot X ask only on keys that end in X, so the
//! receiver knows who asked without trusting the message ([`Keys::sender_of`]), and a message
//! that names another sender than its key (an acceptance "from agent A" asked by S1) is a
//! forgery.

/// The first chunk of every capmesh key expression.
pub const ROOT: &str = "capmesh";

/// Key expressions of one fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    fleet: String,
}

/// A fleet, robot or scope name that cannot be one chunk of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a valid key expression chunk (use letters, digits, '-', '_' or '.')")]
pub struct BadChunk(pub String);

/// Checks that `name` can stand as one chunk: non-empty, no `/`, no wildcard characters.
pub fn check_chunk(name: &str) -> Result<(), BadChunk> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(BadChunk(name.to_string()))
    }
}

impl Keys {
    /// The keys of `fleet`.
    pub fn new(fleet: &str) -> Result<Self, BadChunk> {
        check_chunk(fleet)?;
        Ok(Self {
            fleet: fleet.to_string(),
        })
    }

    /// The fleet's name.
    pub fn fleet(&self) -> &str {
        &self.fleet
    }

    /// Where robot `from` asks favor and capability requests of a scope: every listener's
    /// key on that scope (`.../favor/*/<from>`).
    pub fn favor(&self, scope: &str, from: &str) -> String {
        format!("{ROOT}/{}/scope/{scope}/favor/*/{from}", self.fleet)
    }

    /// Where `robot` takes favor and capability requests on `scope`, from anyone (its
    /// queryable, `.../favor/<robot>/*`).
    pub fn favor_of(&self, scope: &str, robot: &str) -> String {
        format!("{ROOT}/{}/scope/{scope}/favor/{robot}/*", self.fleet)
    }

    /// Where `robot` answers `from`'s request on `scope` (the key of its answer).
    pub fn favor_answer(&self, scope: &str, robot: &str, from: &str) -> String {
        format!("{ROOT}/{}/scope/{scope}/favor/{robot}/{from}", self.fleet)
    }

    /// A benchmark's raw echo on a scope, asked on every echo's key (`.../raw/*`): the same
    /// routing as [`Keys::favor`], no capmesh logic, so a round on it is the floor a favor
    /// round is measured against.
    pub fn raw(&self, scope: &str) -> String {
        format!("{ROOT}/{}/scope/{scope}/raw/*", self.fleet)
    }

    /// Where `robot`'s raw echo on `scope` answers (as [`Keys::favor_of`]).
    pub fn raw_of(&self, scope: &str, robot: &str) -> String {
        format!("{ROOT}/{}/scope/{scope}/raw/{robot}", self.fleet)
    }

    /// Where a robot takes job offers (from operators; robots hand a subcontract over on
    /// [`Keys::rpc`]): `.../robot/<robot>/offer/*`, under the robot's [`Keys::addressed`]
    /// queryable. An offer names no sender (access control lets only operators ask there).
    /// Who may offer may also ask there what became of an offer
    /// ([`crate::Message::WhatBecameOf`], answered with [`crate::Message::OfferFate`]).
    pub fn offer(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/offer/*", self.fleet)
    }

    /// Everything addressed to `robot`, its one queryable: `.../robot/<robot>/*/*`, the
    /// kind chunk saying what it is ([`Keys::addressed_kind`]: `offer`, `rpc` or `body`). No other
    /// capmesh key has two chunks after the robot's id.
    pub fn addressed(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/*/*", self.fleet)
    }

    /// The kind chunk of a key addressed to a robot (`.../robot/<id>/<kind>/<x>`): `offer`,
    /// `rpc`, or whatever else was asked there; `None` for a key of another shape.
    pub fn addressed_kind<'k>(&self, key: &'k str) -> Option<&'k str> {
        let parts: Vec<&str> = self.chunks(key)?.collect();
        match parts.as_slice() {
            ["robot", _, kind, _] => Some(*kind),
            _ => None,
        }
    }

    /// Where robot `from` asks `robot` (acceptances, renewals, releases, leaves, steps,
    /// hand-overs): `robot`'s request/reply endpoint, on `from`'s own chunk. An observer that
    /// names no robot asks as `*` (only [`crate::Message::Hello`] is answered to it), and a
    /// dispatcher its hello as its own name (the one rpc key a secure fleet lets it ask).
    pub fn rpc(&self, robot: &str, from: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/rpc/{from}", self.fleet)
    }

    /// `robot`'s request/reply endpoint, from anyone (`.../rpc/*`; the robot's queryable is
    /// [`Keys::addressed`], which holds it).
    pub fn rpc_of(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/rpc/*", self.fleet)
    }

    /// A robot's telemetry: its [`crate::Message::Status`] (state, LED, pose, battery) and
    /// its [`crate::Message::Event`]s (favor traffic, actions), on one declared publisher so
    /// that the robot sends neither when nobody subscribes (zenoh's writer-side filtering).
    pub fn telemetry(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/telemetry", self.fleet)
    }

    /// Every robot's telemetry.
    pub fn all_telemetry(&self) -> String {
        format!("{ROOT}/{}/robot/*/telemetry", self.fleet)
    }

    /// A robot's Phase 1 outcomes.
    pub fn decision(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/decision", self.fleet)
    }

    /// Every robot's Phase 1 outcomes.
    pub fn all_decisions(&self) -> String {
        format!("{ROOT}/{}/robot/*/decision", self.fleet)
    }

    /// A robot's liveliness token.
    pub fn alive(&self, robot: &str) -> String {
        format!("{ROOT}/{}/alive/{robot}", self.fleet)
    }

    /// Every robot's liveliness token.
    pub fn all_alive(&self) -> String {
        format!("{ROOT}/{}/alive/*", self.fleet)
    }

    /// A robot's body: the physics stub (or a real robot's driver) serves actions here.
    pub fn act(&self, robot: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/act", self.fleet)
    }

    /// Every robot's body (the physics stub serves them all).
    pub fn all_act(&self) -> String {
        format!("{ROOT}/{}/robot/*/act", self.fleet)
    }

    /// Where `from` (the physics stub, `world`, or the robot's own driver, as the robot's
    /// id) tells `robot` the state of its body (battery, pose, tower, what it holds):
    /// `.../robot/<robot>/body/<from>`, a query to the robot's [`Keys::addressed`] queryable
    /// (so the robot declares no subscriber for it), answered with nothing.
    pub fn body(&self, robot: &str, from: &str) -> String {
        format!("{ROOT}/{}/robot/{robot}/body/{from}", self.fleet)
    }

    /// The world as observers see it (the physics stub's [`crate::messages::driver_to_robot::Snapshot`]s).
    pub fn world_snapshot(&self) -> String {
        format!("{ROOT}/{}/world/snapshot", self.fleet)
    }

    /// Where the world (`capmesh world`) lays out and clears job sites
    /// ([`crate::messages::to_world`]).
    pub fn world_site(&self) -> String {
        format!("{ROOT}/{}/world/site", self.fleet)
    }

    /// Where `agent`'s team shares its ODKG updates: one of the agent's own keys, since the
    /// agent alone publishes them (members report outcomes to it), so access control lets
    /// nobody else write into the team's graph.
    pub fn team_odkg(&self, agent: &str) -> String {
        format!("{ROOT}/{}/robot/{agent}/odkg", self.fleet)
    }

    /// Every team's ODKG updates.
    pub fn all_team_odkg(&self) -> String {
        format!("{ROOT}/{}/robot/*/odkg", self.fleet)
    }

    /// Where operator `from` asks dispatcher `dispatcher` a request of `kind` (`submit`,
    /// `jobs` or `cancel`: [`crate::messages::operator_to_dispatcher::Request::kind`]):
    /// `.../dispatch/<dispatcher>/<kind>/<from>`. The kind and the sender are chunks of
    /// their own so that a secure fleet's access control can let only operators submit and
    /// cancel, each only as itself.
    pub fn dispatch(&self, dispatcher: &str, kind: &str, from: &str) -> String {
        format!("{ROOT}/{}/dispatch/{dispatcher}/{kind}/{from}", self.fleet)
    }

    /// Dispatcher `dispatcher`'s one queryable: `.../dispatch/<dispatcher>/*/*`.
    pub fn dispatcher(&self, dispatcher: &str) -> String {
        format!("{ROOT}/{}/dispatch/{dispatcher}/*/*", self.fleet)
    }

    /// The kind chunk of a dispatcher key (`.../dispatch/<d>/<kind>/<from>`); `None` for a
    /// key of another shape.
    pub fn dispatch_kind<'k>(&self, key: &'k str) -> Option<&'k str> {
        let parts: Vec<&str> = self.chunks(key)?.collect();
        match parts.as_slice() {
            ["dispatch", _, kind, _] => Some(*kind),
            _ => None,
        }
    }

    /// The robot id in a key expression of this fleet (`.../robot/<id>/...`,
    /// `.../alive/<id>` or `.../scope/<scope>/favor/<id>/<from>`): whose key it is.
    pub fn robot_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let mut parts = self.chunks(key)?;
        match parts.next()? {
            "robot" | "alive" => parts.next(),
            "scope" => match (parts.next(), parts.next(), parts.next(), parts.next()) {
                (Some(_), Some("favor"), Some(robot), Some(_)) if parts.next().is_none() => {
                    Some(robot)
                }
                _ => None,
            },
            _ => None,
        }
    }

    /// Who asked on a request key of this fleet (`.../robot/<id>/rpc/<from>` or
    /// `.../scope/<scope>/favor/<id>/<from>`): `<from>`, when it is one robot's name (not a
    /// wildcard). On a secure fleet only `<from>` itself may ask there.
    pub fn sender_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let parts: Vec<&str> = self.chunks(key)?.collect();
        let from = match parts.as_slice() {
            ["robot", _, "rpc", from] => *from,
            ["scope", _, "favor", _, from] => *from,
            _ => return None,
        };
        check_chunk(from).ok().map(|_| from)
    }

    /// The key robot `me` answers a request asked on `asked` with: the one of its own keys
    /// the request reaches (`.../robot/<me>/offer/<x>`, `.../robot/<me>/rpc/<from>`,
    /// `.../scope/<scope>/favor/<me>/<from>`), never the request's wildcard, so an answer
    /// always names who sent it (what access control checks). `None` for a key of none of
    /// those kinds.
    pub fn answer_key(&self, asked: &str, me: &str) -> Option<String> {
        let parts: Vec<&str> = self.chunks(asked)?.collect();
        match parts.as_slice() {
            ["robot", _, "offer", x] => Some(format!("{ROOT}/{}/robot/{me}/offer/{x}", self.fleet)),
            ["robot", _, "rpc", from] => Some(self.rpc(me, from)),
            ["scope", scope, "favor", _, from] => Some(self.favor_answer(scope, me, from)),
            _ => None,
        }
    }

    /// The chunks of `key` after `capmesh/<fleet>/`, if it is a key of this fleet.
    fn chunks<'k>(&self, key: &'k str) -> Option<std::str::Split<'k, char>> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest.strip_prefix(self.fleet.as_str())?.strip_prefix('/')?;
        Some(rest.split('/'))
    }
}

/// The scope of a grid cell (`c<x>_<y>`, negative coordinates allowed as `m<n>`).
pub fn cell_scope(cx: i64, cy: i64) -> String {
    let part = |v: i64| {
        if v < 0 {
            format!("m{}", -v)
        } else {
            v.to_string()
        }
    };
    format!("c{}_{}", part(cx), part(cy))
}

/// The cell of a floor position for a grid of `cell_units` (the communication range).
pub fn cell_of(x_units: f64, y_units: f64, cell_units: f64) -> (i64, i64) {
    let size = if cell_units > 0.0 { cell_units } else { 1.0 };
    (
        (x_units / size).floor() as i64,
        (y_units / size).floor() as i64,
    )
}

/// The 3 x 3 cells around cell `(cx, cy)`, its own included: the scopes a robot in that
/// cell asks (it listens on its own cell only).
pub fn neighbourhood(cx: i64, cy: i64) -> Vec<String> {
    let mut out = Vec::with_capacity(9);
    for dy in -1..=1 {
        for dx in -1..=1 {
            out.push(cell_scope(cx + dx, cy + dy));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_scoped_by_fleet_and_robot() {
        let k = Keys::new("paper").unwrap();
        assert_eq!(k.favor("c3_4", "S1"), "capmesh/paper/scope/c3_4/favor/*/S1");
        assert_eq!(
            k.favor_of("c3_4", "M1"),
            "capmesh/paper/scope/c3_4/favor/M1/*"
        );
        let answer = k.favor_answer("c3_4", "M1", "S1");
        assert_eq!(k.robot_of(&answer), Some("M1"));
        assert_eq!(k.sender_of(&answer), Some("S1"));
        assert_eq!(k.sender_of(&k.favor("c3_4", "S1")), Some("S1"));
        assert_eq!(k.robot_of("capmesh/paper/scope/c3_4/favor/M1"), None);
        assert_eq!(k.offer("M1"), "capmesh/paper/robot/M1/offer/*");
        assert_eq!(k.addressed("M1"), "capmesh/paper/robot/M1/*/*");
        assert_eq!(k.addressed_kind(&k.offer("M1")), Some("offer"));
        assert_eq!(k.addressed_kind(&k.rpc("M1", "S1")), Some("rpc"));
        assert_eq!(k.addressed_kind(&k.body("M1", "world")), Some("body"));
        assert_eq!(k.addressed_kind(&k.telemetry("M1")), None);
        assert_eq!(k.addressed_kind(&k.act("M1")), None);
        assert_eq!(
            k.sender_of(&k.offer("M1")),
            None,
            "an offer names no sender"
        );
        assert_eq!(k.rpc("M1", "S1"), "capmesh/paper/robot/M1/rpc/S1");
        assert_eq!(k.rpc_of("M1"), "capmesh/paper/robot/M1/rpc/*");
        assert_eq!(k.sender_of(&k.rpc("M1", "S1")), Some("S1"));
        assert_eq!(
            k.sender_of(&k.rpc("*", "*")),
            None,
            "an observer names nobody"
        );
        assert_eq!(k.sender_of(&k.rpc_of("M1")), None);
        assert_eq!(k.sender_of(&k.telemetry("M1")), None);
        assert_eq!(k.robot_of(&k.team_odkg("M2")), Some("M2"));
        assert_eq!(
            k.answer_key(&k.favor("c3_4", "S1"), "M1"),
            Some(answer.clone())
        );
        assert_eq!(
            k.answer_key(&k.rpc("*", "S1"), "M1"),
            Some(k.rpc("M1", "S1"))
        );
        assert_eq!(k.answer_key(&k.offer("*"), "M1"), Some(k.offer("M1")));
        assert_eq!(k.answer_key(&k.telemetry("M1"), "M1"), None);
        assert_eq!(k.world_site(), "capmesh/paper/world/site");
        let submit = k.dispatch("main", "submit", "ops");
        assert_eq!(submit, "capmesh/paper/dispatch/main/submit/ops");
        assert_eq!(k.dispatcher("main"), "capmesh/paper/dispatch/main/*/*");
        assert_eq!(k.dispatch_kind(&submit), Some("submit"));
        assert_eq!(k.dispatch_kind(&k.offer("M1")), None);
        assert_eq!(
            k.robot_of(&submit),
            None,
            "a dispatcher's key is no robot's"
        );
        assert_eq!(k.sender_of(&submit), None, "operators are not robots");
        assert_eq!(k.robot_of("capmesh/paper/robot/M1/telemetry"), Some("M1"));
        assert_eq!(k.robot_of("capmesh/paper/alive/O4"), Some("O4"));
        assert_eq!(k.robot_of("capmesh/other/alive/O4"), None);
        assert!(Keys::new("a/b").is_err());
        assert!(Keys::new("*").is_err());
        assert!(check_chunk("").is_err());
    }

    #[test]
    fn cells_and_their_neighbourhood() {
        assert_eq!(cell_of(25.0, -0.5, 10.0), (2, -1));
        assert_eq!(cell_scope(2, -1), "c2_m1");
        let scopes = neighbourhood(0, 0);
        assert_eq!(scopes.len(), 9);
        assert!(scopes.contains(&"c0_0".to_string()) && scopes.contains(&"cm1_1".to_string()));
        for s in &scopes {
            check_chunk(s).unwrap();
        }
    }
}
