//! iceoryx2 enforces `max_publishers` of a one-publisher service across nodes: a second
//! publisher on `hil/command` is refused with the reason named, and stays refused.
use hil_interfaces::*;

#[test]
fn a_second_publisher_on_a_one_publisher_service_is_refused() {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    let name = format!("tpub_{}_{nanos:x}", std::process::id());
    {
        let a = Domain::open(&name, "first", false).unwrap();
        let b = Domain::open(&name, "second", false).unwrap();
        let _first = a.publisher(&topic::COMMAND).unwrap();
        for attempt in 0..2 {
            let e = b.publisher(&topic::COMMAND).err().expect("a second publisher was admitted");
            let iceoryx2 =
                e.iceoryx2().and_then(|i| i.downcast_ref::<iceoryx2::port::publisher::PublisherCreateError>());
            assert!(iceoryx2.is_some(), "{attempt}: iceoryx2's own error is kept: {e:?}");
            let e = Chain(&e).to_string();
            assert!(e.contains("hil/command") && e.contains("ExceedsMaxSupportedPublishers"), "{attempt}: {e}");
        }
        assert_eq!(pubsub_counts(&b.topic(&topic::COMMAND).unwrap()).0, 1);
    }
    hil_interfaces::cleanup::remove(&name).unwrap();
}
