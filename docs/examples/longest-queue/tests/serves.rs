use plugin_api::{features, testing, ActMode, Controller, ControllerPlugin};

#[test]
fn serves_the_longest_queue() {
    // One junction: lane 0 green in action 0, lane 1 green in action 1.
    let agent = testing::agent("j", &["Gr", "rG"], &[(0, 0), (1, 0)]);
    let spec = testing::spec(vec![agent], &[features::QUEUE]);
    let mut c = longest_queue::LongestQueue::create(&spec, "", 0).unwrap();
    let mut obs = testing::observation(&spec);
    testing::set_lane(&mut obs, 0, 1, 0, 4.0); // agent 0, lane 1, feature 0 (queue) = 4
    assert_eq!(c.act(&obs, ActMode::Eval).unwrap(), [1]);
}
