//! Robots lost mid-job: a helper replaced (also one holding a box), a subcontract handed
//! over, an agent taken over by a member or its job re-offered, and no job done twice.

use super::*;

/// The next `committed` record on `decisions`.
async fn committed(decisions: &Decisions) -> JobRecord {
    use capmesh_protocol::{wire, Message};
    loop {
        let sample = decisions.recv_async().await.unwrap();
        if let Ok(Message::JobRecord(r)) = wire::decode(&sample.payload().to_bytes()) {
            if r.status == JobStatus::Committed {
                return r;
            }
        }
    }
}

/// Takes robot `id` off the mesh: its session closes (its liveliness token goes, its steps
/// fail).
async fn close_robot(sim: &Simulation, id: &str) {
    sim.fleet()
        .robot(id)
        .unwrap()
        .session()
        .close()
        .await
        .unwrap();
}

/// Runs job2 (Method 1) to S2 to its final record while `beside` runs; the record and what
/// `beside` gave.
async fn job2_to_s2_while<T>(
    sim: &Simulation,
    s: &Scenario,
    what: &str,
    beside: impl Future<Output = T>,
) -> (JobRecord, T) {
    let job = s.job("job2").unwrap();
    while_running(
        what,
        sim.run_job(first_run(job, "S2", Method::Passive)),
        beside,
    )
    .await
}

/// Awaits `run` (a job run to its final record) while `beside` runs, both under one
/// deadline named `what`: the run's result, unwrapped, and what `beside` gave.
async fn while_running<R, E: std::fmt::Debug, T>(
    what: &str,
    run: impl Future<Output = Result<R, E>>,
    beside: impl Future<Output = T>,
) -> (R, T) {
    let (result, out) = within(what, async { tokio::join!(run, beside) }).await;
    (result.unwrap(), out)
}

/// A helper that vanishes in the middle of the job (its session closes: its liveliness
/// token goes, its steps fail) is replaced by a new favor round, the team plans again from
/// what its graph knows, and the job still ends done, with the new helper.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_lost_mid_job_is_replaced_and_the_job_ends_done() {
    let (s, sim, decisions) = slow_sim_watching("jobslost", "S2").await;
    let lose_the_helper = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        // Let S1 get going, then take it off the mesh.
        tokio::time::sleep(Duration::from_millis(500)).await;
        close_robot(&sim, "S1").await;
    };
    let (record, ()) = job2_to_s2_while(&sim, &s, "job2 with a lost helper", lose_the_helper).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert!(record.rounds > 1, "a replacement round ran: {record:?}");
    assert_eq!(record.mode, Some(WorkingMode::Partnership), "{record:?}");
    assert_eq!(record.helpers.len(), 1, "{record:?}");
    assert_ne!(record.helpers, strings(&["S1"]), "{record:?}");
    let g = sim.fleet().robot("S2").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g), "the graph says the job is done");
    assert!(!robots_in(&g).contains("S1"), "S1 left the robot layer");
}

/// A helper lost while it holds a box: the world drops the box beside the lost robot's body
/// (`World::power_down`), the team no longer takes it as located, looks for it, and the
/// replacement picks it up; the job ends done. (Before, the new plan grasped at the box's
/// old place and the job failed: "robot `S1`'s component 1 holds it".)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_helper_lost_holding_a_box_drops_it_and_the_job_ends_done() {
    let (s, sim, decisions) = slow_sim_watching("jobslostbox", "S2").await;
    let lose_the_helper = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        let held = loop {
            let body = sim.world().with_world(|w| w.body("S1")).unwrap();
            if let Some((_, b)) = body.holding.first() {
                break b.clone();
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        close_robot(&sim, "S1").await;
        held
    };
    let what = "job2 with a helper lost holding a box";
    let (record, held) = job2_to_s2_while(&sim, &s, what, lose_the_helper).await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert!(record.rounds > 1, "a replacement round ran: {record:?}");
    assert!(!record.helpers.contains(&"S1".to_string()), "{record:?}");
    // S1's body stays where it stopped, holding nothing (the site, cleared at the end, took
    // the box with it).
    let s1 = sim.world().with_world(|w| w.body("S1")).unwrap();
    assert!(s1.holding.is_empty(), "{held}: {s1:?}");
    let g = sim.fleet().robot("S2").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g), "the graph says the job is done");
}

/// A subcontract hands the job over: the helper does it as its own agent, and the robot
/// that received it is free (idle) while the helper works; it reports the job done when
/// the helper does.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subcontract_hands_the_job_over_and_frees_the_agent() {
    let (s, sim, decisions) = slow_sim_watching("jobsover", "S2").await;
    let watch = async {
        let r = committed(&decisions).await;
        assert_eq!(r.mode, Some(WorkingMode::Subcontract), "{r:?}");
        // While S1 works, S2 is free.
        loop {
            let (s2, s1) = (
                sim.fleet().robot("S2").unwrap().state(),
                sim.fleet().robot("S1").unwrap().state(),
            );
            if s2 == RobotState::Idle {
                assert!(
                    matches!(s1, RobotState::Agent | RobotState::Busy),
                    "S1 works the job: {s1:?}"
                );
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    };
    let job = s.job("job2").unwrap();
    let (record, ()) = while_running(
        "job2 subcontracted",
        sim.run_job(first_run(job, "S2", Method::Active)),
        watch,
    )
    .await;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.helpers, strings(&["S1"]), "{record:?}");
    assert!(
        record.completion_s.unwrap() > 0.0 && record.actions > 0,
        "{record:?}"
    );
    // The job's graph is S1's: it led the job.
    let g = sim.fleet().robot("S1").unwrap().team_graph().unwrap();
    assert!(job_layer_done(&g));
    assert_eq!(robots_in(&g), BTreeSet::from(["S1".to_string()]));
}

/// Every record on the fleet's decision keys: declared before a job is offered, so that
/// [`finals_of`] can count its final records.
async fn all_records(sim: &Simulation) -> Decisions {
    let key = sim.fleet().keys().all_decisions();
    within("records", async {
        sim.fleet().client().declare_subscriber(key).await
    })
    .await
    .unwrap()
}

/// The final records (not `committed`) of offer `offer_id` published so far (and in the
/// next half second).
async fn finals_of(records: &Decisions, offer_id: u64) -> Vec<JobRecord> {
    use capmesh_protocol::{wire, Message};
    let mut out = Vec::new();
    while let Ok(Ok(sample)) =
        tokio::time::timeout(Duration::from_millis(500), records.recv_async()).await
    {
        if let Ok(Message::JobRecord(r)) = wire::decode(&sample.payload().to_bytes()) {
            if r.offer_id == offer_id && r.status != JobStatus::Committed {
                out.push(r);
            }
        }
    }
    out
}

/// Waits until `robot` holds a team graph in which it is a member (the agent shared the
/// team's robot layer): what a member needs to take the job over.
async fn knows_its_team(sim: &Simulation, robot: &str) {
    within("the team's graph reaches the member", async {
        loop {
            let g = sim.fleet().robot(robot).unwrap().team_graph();
            if g.is_some_and(|g| robots_in(&g).contains(robot)) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
}

/// The agent vanishes in the middle of the job (its session closes: its liveliness token
/// goes): S1, the only surviving member, is the successor (the lowest live id of the team's
/// graph), takes the job over as its agent and finishes it from what the graph knows; the
/// final record says so, and it is the job's one final record.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_lost_mid_job_is_taken_over_by_a_member() {
    let (s, sim, decisions) = slow_sim_watching("jobstakeover", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_agent = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        knows_its_team(&sim, "S1").await;
        close_robot(&sim, "S2").await;
    };
    let job = s.job("job2").unwrap();
    let (followed, ()) = while_running(
        "job2 with a lost agent",
        sim.run_job_followed(first_run(job, "S2", Method::Passive)),
        lose_the_agent,
    )
    .await;
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(record.agent, "S1", "{record:?}");
    assert_eq!(
        record.history,
        strings(&["taken over by S1 after S2 was lost"]),
        "{record:?}"
    );
    assert_eq!(followed.reoffers, 0, "{followed:?}");
    assert_eq!(followed.lost, strings(&["S2"]), "{followed:?}");
    assert!(record.completion_s.is_some_and(|c| c > 0.0), "{record:?}");
    let s1 = sim.fleet().robot("S1").unwrap();
    assert_eq!(s1.stats().taken_over, 1);
    let g = s1.team_graph().unwrap();
    assert!(job_layer_done(&g), "S1's graph says the job is done");
    assert!(!robots_in(&g).contains("S2"), "S2 left the robot layer");
    let finals = finals_of(&records, record.offer_id).await;
    assert_eq!(finals.len(), 1, "one final record: {finals:?}");
}

/// The agent and its only helper vanish mid-job: no member survives, so whoever offered
/// the job (the simulation, watching the agent's liveliness) re-offers it, with the site as
/// it stands, to the live robot nearest the table (or the next, when that one cannot take
/// it), which starts Phase 1 afresh and finishes it; the final record says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_lost_with_its_team_is_re_offered_and_done_by_others() {
    let (s, sim, decisions) = slow_sim_watching("jobsreoffer", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_team = async {
        let r = committed(&decisions).await;
        assert_eq!(r.helpers, strings(&["S1"]), "{r:?}");
        knows_its_team(&sim, "S1").await;
        for id in ["S1", "S2"] {
            close_robot(&sim, id).await;
        }
    };
    let job = s.job("job2").unwrap();
    let (followed, ()) = while_running(
        "job2 with its team lost",
        sim.run_job_followed(first_run(job, "S2", Method::Passive)),
        lose_the_team,
    )
    .await;
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{:?}", followed.refusals);
    assert!(
        !["S1", "S2"].contains(&record.agent.as_str()),
        "done by another robot: {record:?}"
    );
    assert!(
        !record.helpers.iter().any(|h| h == "S1" || h == "S2"),
        "{record:?}"
    );
    // The nearest live robot may refuse it or find it infeasible from where it stands; the
    // next one is asked then.
    assert!(followed.reoffers >= 1, "{followed:?}");
    assert_eq!(
        record.history,
        [format!(
            "re-offered to {} after S2 was lost and no member took the job over",
            record.agent
        )],
        "{record:?}"
    );
    assert!(record.completion_s.is_some_and(|c| c > 0.0), "{record:?}");
    let finals = finals_of(&records, record.offer_id).await;
    assert_eq!(finals.len(), 1, "one final record: {finals:?}");
}

/// A subcontracting agent lost *after* it handed the job over: the helper does the job as
/// its own agent, so whoever follows the job takes the helper's final record as the job's
/// (`finished by S1, ...`) instead of re-offering it: the job is done once, by S1.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subcontracting_agent_lost_after_the_hand_over_does_not_have_the_job_done_twice() {
    let (s, sim, decisions) = slow_sim_watching("jobssubcontractlost", "S2").await;
    let records = all_records(&sim).await;
    let lose_the_agent = async {
        let r = committed(&decisions).await;
        assert_eq!(r.mode, Some(WorkingMode::Subcontract), "{r:?}");
        // S1 works the job as its own agent.
        loop {
            let s1 = sim.fleet().robot("S1").unwrap().state();
            if matches!(s1, RobotState::Agent | RobotState::Busy) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        close_robot(&sim, "S2").await;
    };
    let job = s.job("job2").unwrap();
    let what = "job2 subcontracted, its agent lost";
    let run = sim.run_job_followed(first_run(job, "S2", Method::Active));
    let (followed, ()) = while_running(what, run, lose_the_agent).await;
    let record = &followed.record;
    assert_eq!(record.status, JobStatus::Done, "{record:?}");
    assert_eq!(followed.reoffers, 0, "not re-offered: {followed:?}");
    assert_eq!(
        record.history,
        strings(&["finished by S1, to whom S2 had handed it over, after S2 was lost"]),
        "{record:?}"
    );
    // Nobody else did it: no other robot's record of this offer says done.
    let finals = finals_of(&records, record.offer_id).await;
    assert!(
        finals
            .iter()
            .all(|r| r.status != JobStatus::Done || r.agent == "S2"),
        "{finals:?}"
    );
}
