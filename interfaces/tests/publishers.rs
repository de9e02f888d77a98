//! iceoryx2 enforces `max_publishers` of a one-publisher service across nodes.
use hil_interfaces::*;

#[test]
fn a_second_publisher_on_a_one_publisher_service_is_refused() {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    let name = format!("tpub_{}_{nanos:x}", std::process::id());
    {
        let a = Domain::open(&name, "first", false).unwrap();
        let b = Domain::open(&name, "second", false).unwrap();
        let first = a.publisher(&topic::COMMAND).unwrap();
        let svc = b.topic(&topic::COMMAND).unwrap();
        println!("counts after the first: {:?}", pubsub_counts(&svc));
        let second = b.publisher(&topic::COMMAND);
        println!("counts after the second: {:?}", pubsub_counts(&svc));
        let third = b.publisher(&topic::COMMAND);
        println!("second: {:?}", second.as_ref().err().map(|e| e.to_string()));
        println!("third: {:?}", third.as_ref().err().map(|e| e.to_string()));
        drop(first);
        assert!(second.is_err(), "the second publisher was admitted");
    }
    hil_interfaces::cleanup::remove(&name).unwrap();
}
