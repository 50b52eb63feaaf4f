//! A service opened with another payload type (another build, another protocol) is refused
//! at start-up with an error that names the service, not with a crash or a silent mismatch.

use iceoryx2::prelude::*;
use vtolflock_common::role::Role;
use vtolflock_common::run::RunId;
use vtolflock_common::scenario::Scenario;
use vtolflock_common::services::{self, Sizing};

#[test]
fn a_service_of_another_payload_type_is_refused_clearly() {
    let base = std::env::temp_dir().join(format!("vtf-types-{}", std::process::id()));
    // SAFETY: set before any thread of this test binary reads the environment.
    unsafe { std::env::set_var("VTOLFLOCK_RUN_BASE", &base) };
    let run = RunId::fresh();
    run.create_dir().expect("run dir");
    let node = services::node::<services::Ipc>(&run, Role::Tool("intruder")).expect("node");
    // Another build's idea of the command service: a bare u64 payload.
    let name: ServiceName = "vtolflock/command/3".try_into().expect("name");
    let _foreign = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .create()
        .expect("foreign service");
    let s = Scenario::paper().expect("paper");
    let err = services::command(&node, Sizing::of(&s), 3).expect_err("type mismatch");
    let text = err.to_string();
    assert!(text.contains("vtolflock/command/3"), "{text}");
    assert!(text.contains("another vtolflock build"), "{text}");
    drop(_foreign);
    drop(node);
    let _ = run.remove_all();
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
    let _ = std::fs::remove_dir_all(&base);
}
