//! The wire decoder, fed anything: it must never panic nor allocate what a forged length
//! claims, whatever decodes must re-encode to the same bytes, and every robot or job a
//! message carries (and a site request) must survive validation (the receiver's first step).
#![no_main]

use capmesh_protocol::messages::neighbour_to_agent::{Answer, Response};
use capmesh_protocol::wire::{decode, encode, Message};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(message) = decode(data) else {
        return;
    };
    let bytes = encode(&message).expect("a message that decoded encodes again");
    let again = decode(&bytes).expect("what was encoded decodes");
    assert_eq!(
        encode(&again).ok(),
        Some(bytes),
        "encode ∘ decode is stable"
    );
    match &message {
        Message::JobOffer(offer) => {
            let _ = offer.job.validate();
        }
        Message::Accept(accept) => {
            let _ = accept.offer.job.validate();
        }
        Message::Answer(Response {
            answer: Answer::Grant(g),
            ..
        }) => {
            let _ = g.helper.validate();
        }
        Message::Answer(Response {
            answer: Answer::Configuration(c),
            ..
        }) => {
            let _ = c.robot.validate();
        }
        Message::LaySite(lay) => {
            let _ = lay.validate();
        }
        _ => {}
    }
});
