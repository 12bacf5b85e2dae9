use super::*;

#[test]
fn labelled_scans_fuse_into_classes() {
    let mut map = SemanticOctree::new(SemanticMapConfig::new(0.05, 8)).expect("map");
    let cfg = InsertConfig::default();
    for k in 0..4 {
        let scan = test_scan(8, Point3::new(0.05 * f64::from(k), 0.0, 0.0));
        let stats = map.insert_scan(&scan, &cfg).expect("insert");
        assert_eq!(stats.points, scan.points_in_world.len());
        assert!(stats.free_cells > 1000);
    }
    let wall = map
        .query(&Point3::new(0.01, 0.0, 2.51))
        .expect("wall known");
    assert!(wall.occupied);
    let (class, conf) = wall.class.expect("labelled");
    assert_eq!(class, 2);
    assert!(conf > 0.9, "{conf}");
    assert_eq!(wall.color, Some(map.palette().color(2)));
    let floor = map
        .query(&Point3::new(0.2, -0.99, 1.0))
        .expect("floor known");
    assert_eq!(floor.class.map(|c| c.0), Some(5));
    let dist = map
        .class_distribution(&Point3::new(0.2, -0.99, 1.0))
        .expect("dist");
    assert!((dist.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    let air = map.query(&Point3::new(0.0, 0.0, 1.2)).expect("air known");
    assert!(!air.occupied && air.class.is_none() && air.color.is_none());
    assert!(map.query(&Point3::new(0.0, 5.0, -3.0)).is_none());
    let occupied = map.occupied_leaves().count();
    assert!(occupied > 1000 && occupied < map.leaves().count());
    assert!(map.occupied_leaves().all(|v| v.class.is_some()));
    assert!(map.memory_bytes() > 0 && map.allocated_bytes() >= map.memory_bytes() / 2);

    // Occupancy only: grey, unlabelled cells.
    let pts = [Point3::new(0.5f32, 0.5, 1.5)];
    map.insert_points_occupancy_only(Point3::origin(), &pts, &cfg)
        .expect("insert");
    let v = map.query(&Point3::new(0.5, 0.5, 1.5)).expect("known");
    assert!(v.occupied && v.class.is_none());
    assert_eq!(v.color, Some(UNLABELLED));

    // Rebuild after a loop closure.
    map.clear();
    assert!(map.tree().is_empty() && map.classes().is_empty());
    map.insert_scan(&test_scan(8, Point3::origin()), &cfg)
        .expect("insert");
    assert!(map.query(&Point3::new(0.01, 0.0, 2.51)).is_some());
}

#[test]
fn scans_without_free_space_and_malformed_scans() {
    let mut map = SemanticOctree::new(SemanticMapConfig::new(0.1, 8)).expect("map");
    let cfg = InsertConfig {
        free_space: false,
        ..InsertConfig::default()
    };
    let stats = map
        .insert_scan(&test_scan(8, Point3::origin()), &cfg)
        .expect("insert");
    assert_eq!(stats.free_cells, 0);
    assert_eq!(map.leaves().filter(|v| !v.occupied).count(), 0);
    let mut bad = test_scan(8, Point3::origin());
    bad.class_probs.pop();
    assert!(map.insert_scan(&bad, &cfg).is_err());
    assert!(SemanticOctree::new(SemanticMapConfig::new(0.1, 0)).is_err());
    assert!(SemanticOctree::new(SemanticMapConfig::new(-1.0, 3)).is_err());
}

#[test]
fn far_points_only_clear_space() {
    let mut map = SemanticOctree::new(SemanticMapConfig::new(0.1, 3)).expect("map");
    let scan = LabelledScan {
        origin_in_world: Point3::origin(),
        points_in_world: vec![Point3::new(0.0, 0.0, 8.0)],
        class_probs: vec![0.1, 0.8, 0.1],
    };
    let stats = map
        .insert_scan(&scan, &InsertConfig::default())
        .expect("insert");
    assert_eq!((stats.out_of_range, stats.occupied_cells), (1, 0));
    assert!(map
        .query(&Point3::new(0.0, 0.0, 4.5))
        .is_some_and(|v| !v.occupied));
    assert!(map.query(&Point3::new(0.0, 0.0, 5.5)).is_none());
}
