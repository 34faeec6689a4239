//! The parent a night fine-tunes when no policy is installed: the newest stored version that
//! can drive the control step, never one of another observation layout.

use phagent::control::observation::OBSERVATION_FIELDS;
use phagent::daemon::nightly::newest_loadable;
use phagent::policy_store::PolicyStore;

use crate::agent::support::{tiny_artifact, tiny_artifact_of};

#[test]
fn a_version_of_the_old_observation_layout_is_never_the_parent() {
    let dir = tempfile::tempdir().unwrap();
    let store = PolicyStore::open(&dir.path().join("policies")).unwrap();
    // The observation before it grew to the filtered entries and the reference.
    let old_layout = &OBSERVATION_FIELDS[..10];
    let (old, _) = tiny_artifact_of(dir.path(), 3, old_layout);
    let old_id = store.add(&old).unwrap();
    assert_eq!(newest_loadable(&store), None, "only an old-layout version");
    let (fitting, _) = tiny_artifact(dir.path(), 1);
    let fitting_id = store.add(&fitting).unwrap();
    // The old one is newer (created 3 minutes after the fixed time, the other 1), and passed over.
    assert_ne!(old_id, fitting_id);
    assert_eq!(newest_loadable(&store), Some(fitting_id.clone()));
    let (newer, _) = tiny_artifact(dir.path(), 5);
    let newer_id = store.add(&newer).unwrap();
    assert_eq!(newest_loadable(&store), Some(newer_id));
}
